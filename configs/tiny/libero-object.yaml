# The LIBERO-Object quick start's training run (vla_scripts/libero_quickstart.py step 2): the tiny fused VLA with
# the parallel token head on 8-step chunks and both cameras (the Meta-World default's recipe) on the scripted
# LIBERO-Object demonstrations, LIBERO's 7-D actions; 3,500 steps of 32 with a cosine learning-rate decay.
# The harness executes 4 actions of each chunk (the checkpoint's policy settings say so).
#   python scripts/collect_libero.py --out libero_out/data    (or run the quick start once)
#   python vla_scripts/train.py --config_path configs/tiny/libero-object.yaml
#   python scripts/eval_libero.py --config configs/eval/libero-object-tiny.yml --init-states 0-9
# Hyperparameters: the registered experiment tiny+mx-libero-object (prismatic/conf/vla.py); this file sets
# run-level fields (checked by tests/configs/test_configs.py).
vla:
  type: tiny+mx-libero-object

dataset_modules: [prismatic.eval.libero.dataset]      # registers the dataset libero_object_scripted
data_root_dir: libero_out/data                         # holds libero_object_scripted/1.0.0/
run_root_dir: libero_out/runs
run_id: libero-object
wandb: false
data_threads: 2
save_interval: 250
export_dtype: fp32                                     # evaluated in fp32 on the CPU
