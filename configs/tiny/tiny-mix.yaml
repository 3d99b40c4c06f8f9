# The tiny mixture (bridge + fractal) on two CPU ranks (gloo) with gradient accumulation 2 (2 x 4 x 2 = 16):
#   python scripts/make_tiny_rlds.py --out /tmp/tiny_rlds --episodes 6 --steps 8 --size 64
#   torchrun --nproc_per_node 2 vla_scripts/train.py --config_path configs/tiny/tiny-mix.yaml
# Hyperparameters: the registered experiment tiny+mx-tiny-mix (prismatic/conf/vla.py); run-level fields only.
vla:
  type: tiny+mx-tiny-mix

data_root_dir: /tmp/tiny_rlds
run_root_dir: /tmp/runs
run_id: tiny-mix
wandb: false
data_threads: 1
