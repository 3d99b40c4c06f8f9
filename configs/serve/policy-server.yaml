# The policy server (prismatic/serving/deploy.py, DeployConfig): POST /act, GET /health, GET /metadata.
#   python vla_scripts/deploy.py --config_path configs/serve/policy-server.yaml [--port 8001 ...]
# On any address other than loopback, set an API key: in the environment (OPENVLA_API_KEY, which keeps it out of
# files and the process list) rather than in this file.
openvla_path: /ckpts/openvla-7b     # a checkpoint in the released HF layout
host: 127.0.0.1
port: 8000
dtype: auto                         # bf16 on CUDA, fp32 on CPU
device: auto
load_in_8bit: false                 # or load_in_4bit: true (bitsandbytes, CUDA)
center_crop: false                  # true for models trained with image augmentation (the LIBERO LoRA recipes)
max_batch_size: 8
