# The LIBERO-Object quick start's tiny VLA with the LIBERO harness (scripts/eval_libero.py --config; flags override
# any key). The release's protocol but for the cameras: the demonstrations were rendered at 128 px, so the
# simulator renders at 128 px here too, the size the checkpoint's policy settings record for its frames
# (cameras[].recorded; a model trained on the release's data keeps 256). Validation initial
# states 0-9 for every choice, 10-19 as the test: pass --init-states.
#   python scripts/eval_libero.py --config configs/eval/libero-object-tiny.yml --init-states 10-19
checkpoint: libero_out/runs/libero-object/hf
suite: libero_object
tasks: all
init_states: "0-9"
out: libero_out/eval/libero-object/validation
video: false
dtype: fp32
wandb: false
