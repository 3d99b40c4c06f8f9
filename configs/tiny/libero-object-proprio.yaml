# The LIBERO-Object quick start's training run with the robot state as an input (`libero_quickstart.py --proprio`):
# the recipe of libero-object.yaml plus LIBERO's 8-D state (end-effector position, axis-angle, the two finger
# positions), one more input token normalized with the dataset's statistics, as OpenVLA-OFT's LIBERO models read it.
#   python scripts/collect_libero.py --out libero_out/data    (or run the quick start once)
#   python vla_scripts/train.py --config_path configs/tiny/libero-object-proprio.yaml
#   python scripts/eval_libero.py --config configs/eval/libero-object-tiny.yml --init-states 0-9 \
#       --checkpoint libero_out/runs/libero-object-proprio/hf --out libero_out/eval/libero-object-proprio/validation
# Hyperparameters: the registered experiment tiny+mx-libero-object-proprio (prismatic/conf/vla.py); this file sets
# run-level fields (checked by tests/configs/test_configs.py).
vla:
  type: tiny+mx-libero-object-proprio

dataset_modules: [prismatic.eval.libero.dataset]      # registers the dataset libero_object_scripted
data_root_dir: libero_out/data                         # holds libero_object_scripted/1.0.0/
run_root_dir: libero_out/runs
run_id: libero-object-proprio
wandb: false
data_threads: 2
save_interval: 250
export_dtype: fp32                                     # evaluated in fp32 on the CPU
