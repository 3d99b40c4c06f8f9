# The quick start's training run (vla_scripts/quickstart.py step 2) in the first release's configuration (token
# head, third-person camera; `quickstart.py --head tokens --action-chunk 1 --no-wrist`): the tiny fused VLA on the
# Meta-World demonstrations, 2,500 steps of 32 with a cosine learning-rate decay, about 24 min on 2 CPU cores. The
# quick start's default, the l1 head with 8-step chunks and the wrist camera, is configs/tiny/metaworld-l1-k8-wrist.yaml.
#   python scripts/collect_metaworld.py --out quickstart_out/data       (or run the quick start once)
#   python vla_scripts/train.py --config_path configs/tiny/metaworld.yaml
# Hyperparameters: the registered experiment tiny+mx-metaworld (prismatic/conf/vla.py); this file sets run-level
# fields and the override listed under `vla:` (checked by tests/configs/test_configs.py).
vla:
  type: tiny+mx-metaworld
  # override: Meta-World's actions are 4-D (xyz delta, gripper), as the quick start passes it
  action_dim: 4

dataset_modules: [prismatic.eval.metaworld.dataset]   # registers the dataset metaworld_mt
data_root_dir: quickstart_out/data                     # holds metaworld_mt/1.0.0/
run_root_dir: quickstart_out/runs
run_id: metaworld
wandb: false
data_threads: 2
export_dtype: fp32                                     # the quick start evaluates in fp32 on the CPU
