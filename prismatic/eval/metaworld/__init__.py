"""Meta-World: env wrapper (:mod:`.env`, primary and wrist cameras), scripted experts and baselines
(:mod:`.experts`), the RLDS dataset registration (:mod:`.dataset`, imports TensorFlow), expert demonstration
collection (:mod:`.collect`), the evaluation harness (:mod:`.evaluate`), the quick start's named variants
(:mod:`.variants`) and the unattended experiment runner (:mod:`.experiments`)."""
