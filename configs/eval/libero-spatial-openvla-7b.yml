# LIBERO-Spatial with the OpenVLA release's protocol (scripts/eval_libero.py --config; flags override any key):
#   python scripts/eval_libero.py --config configs/eval/libero-spatial-openvla-7b.yml [--trials 5 --tasks 0-1]
# The released fine-tuned checkpoint was trained with image augmentation, hence the centre crop. For another suite
# point --checkpoint at its checkpoint and pass --suite (libero_object / libero_goal / libero_10 / libero_90, or a
# LIBERO-PRO suite such as libero_spatial_swap). Keys are scripts/eval_libero.py's options with '_' for '-'.
checkpoint: openvla/openvla-7b-finetuned-libero-spatial   # hub id (local cache first) or a directory
suite: libero_spatial
tasks: all
trials: 50                 # the release's 50 initial states per task: 500 episodes
center_crop: true
out: eval/libero_spatial-openvla-7b
video: false
dtype: auto                # bf16 on CUDA (as the release), fp32 on the CPU
wandb: false
