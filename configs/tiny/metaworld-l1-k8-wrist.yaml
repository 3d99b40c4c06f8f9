# The quick start's training run (vla_scripts/quickstart.py step 2) in its default configuration of 2026-12-22 to
# 2026-12-24 (`quickstart.py --head l1`; the default since: metaworld-tokens-parallel-k8-wrist.yaml): the tiny fused
# VLA with the l1 head on 8-step action chunks, seeing the third-person and the wrist (gripperPOV) cameras; 2,500
# steps of 32 with a cosine learning-rate decay, about 27 min on 2 CPU cores. The quick start evaluates it executing
# 4 actions of each chunk (`--execute-steps 4`, an evaluation setting, not part of the model).
#   python scripts/collect_metaworld.py --out quickstart_out/data       (or run the quick start once)
#   python vla_scripts/train.py --config_path configs/tiny/metaworld-l1-k8-wrist.yaml
# Hyperparameters: the registered experiment tiny+mx-metaworld-l1-k8-wrist (prismatic/conf/vla.py); this file sets
# run-level fields and the override listed under `vla:` (checked by tests/configs/test_configs.py).
vla:
  type: tiny+mx-metaworld-l1-k8-wrist
  # override: Meta-World's actions are 4-D (xyz delta, gripper), as the quick start passes it
  action_dim: 4

dataset_modules: [prismatic.eval.metaworld.dataset]   # registers the dataset metaworld_mt
data_root_dir: quickstart_out/data                     # holds metaworld_mt/1.0.0/
run_root_dir: quickstart_out/runs
run_id: metaworld-l1-k8-wrist
wandb: false
data_threads: 2
export_dtype: fp32                                     # the quick start evaluates in fp32 on the CPU
