# The tiny model on the CPU (same classes and code paths as the 7B, small widths, fp32), on the tiny Bridge-format
# dataset:
#   python scripts/make_tiny_rlds.py --out /tmp/tiny_rlds --episodes 6 --steps 8 --size 64
#   python vla_scripts/train.py --config_path configs/tiny/tiny-bridge.yaml        (--vla.max_steps 20 for a short run)
# Hyperparameters: the registered experiment tiny+mx-tiny-bridge (prismatic/conf/vla.py); run-level fields only.
vla:
  type: tiny+mx-tiny-bridge

data_root_dir: /tmp/tiny_rlds
run_root_dir: /tmp/runs
run_id: tiny-bridge
wandb: false
data_threads: 1
