# TEMPLATE: LoRA fine-tuning of the released OpenVLA 7B on your own RLDS dataset (one GPU). Copy, edit, run:
#   python vla_scripts/train.py --config_path configs/finetune/lora-my-rlds-dataset.yaml
#
# 1. Register your dataset in a Python file (README, "Your own data"), e.g. my_datasets.py:
#      from prismatic.vla.datasets.oxe import ActionEncoding, StateEncoding, register_dataset
#      register_dataset("my_robot", {"image_obs_keys": {"primary": "image"}, ...})
#    and name that file under dataset_modules below (a .py path or a dotted module name).
# 2. Put the RLDS dataset at DATA_ROOT/my_robot/VERSION/ (scripts/convert_to_rlds.py writes one from a folder of
#    episodes), and set data_root_dir.
#
# The recipe is the registered LIBERO LoRA experiment (prismatic/conf/vla.py: r=32, batch 16, lr 5e-4, image
# augmentation, 50k steps); only the dataset is overridden. Add other overrides under `vla:` as you need them
# (tests/configs/test_configs.py checks that this file differs from the registry only in what it lists), e.g.
#   max_steps: 20000          # fewer steps for a small dataset
#   image_aug: false          # then deploy without --center_crop
#   lora_rank: 16
vla:
  type: openvla-7b+lora-libero-spatial
  # overrides:
  data_mix: my_robot                  # the name you registered (or a mixture registered with register_mixture)
  shuffle_buffer_size: 20000          # a small dataset needs a smaller buffer (and less host memory)

dataset_modules: [my_datasets.py]
pretrained_checkpoint: /ckpts/openvla-7b
data_root_dir: /data/my_rlds
run_root_dir: runs
run_id: openvla-7b-lora-my-robot
wandb_project: openvla
# wandb: false                        # to log only to runs/RUN_ID/metrics.jsonl
