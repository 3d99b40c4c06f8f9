"""Meta-World: env wrapper (:mod:`.env`), scripted experts and baselines (:mod:`.experts`), the RLDS dataset
registration (:mod:`.dataset`, imports TensorFlow), expert demonstration collection (:mod:`.collect`) and the
evaluation harness (:mod:`.evaluate`)."""
