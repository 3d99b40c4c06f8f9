"""The policy server's command line as a library: ``DeployConfig``, the checkpoint loader and ``main(argv)``.

``vla_scripts/deploy.py`` calls :func:`main`; tests build the same app with :func:`parse_config` and
:func:`build_app`. The server answers ``POST /act`` (SPEC §6), ``GET /health`` and ``GET /metadata``.

    python vla_scripts/deploy.py --openvla_path DIR [--host 127.0.0.1] [--port 8000] [--api_key K]
                                 [--load_in_8bit | --load_in_4bit] [--dtype bf16] [--vision_dtype bf16]
                                 [--compile] [--center_crop]
    python vla_scripts/deploy.py --openvla_path DIR --dtype w8a8               # int8 on a CPU (see below)

``--dtype w8a8`` (CPU) loads fp32 and gives every linear layer int8 weights and dynamically quantized int8 inputs
(:mod:`prismatic.models.precision`): faster than bf16 on CPUs with AVX512-VNNI but no AMX, slower on AMX Xeons
(docs/benchmarks.md); ``--vision_dtype`` sets the towers + projector's precision apart from the LLM's.

``DIR`` is a checkpoint in the released layout (SPEC §4), or a hub id (``openvla/openvla-7b``: the local cache
first, ``HF_HUB_OFFLINE=1`` honoured). The server binds loopback unless ``--host`` says
otherwise; on any other address, set an API key (``--api_key`` or the ``OPENVLA_API_KEY`` environment variable, which
keeps it out of the process list). What the model needs to act -- the centre crop of a model trained with image
augmentation, how many actions of a chunk to execute -- comes from the checkpoint's ``policy_settings.json``;
``--center_crop true|false`` and ``--execute_steps N`` override it (the log says so). Boolean flags may be given
bare (``--load_in_8bit``) or with a value (``--load_in_8bit true``).

Nothing here imports TensorFlow; torch, the model and uvicorn load only when a policy is loaded or served.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import draccus

API_KEY_ENV = "OPENVLA_API_KEY"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
W8A8 = "w8a8"  # prismatic.models.precision.W8A8 (not imported here: torch loads only with a policy)

logger = logging.getLogger("deploy")


@dataclass
class DeployConfig:
    # fmt: off
    openvla_path: str                                   # Checkpoint directory (released layout) or hub id
    host: str = "127.0.0.1"                             # Address to bind (loopback by default)
    port: int = 8000                                    # Port to bind
    api_key: Optional[str] = None                       # Require this key (X-API-Key or Bearer); else $OPENVLA_API_KEY

    load_in_8bit: bool = False                          # Quantize to 8 bits (bitsandbytes LLM.int8) while loading
    load_in_4bit: bool = False                          # Quantize to 4 bits (bitsandbytes NF4) while loading
    dtype: str = "auto"                                 # auto (bf16 on CUDA, fp32 on CPU) | bf16 | fp16 | fp32 | w8a8
    vision_dtype: str = "same"                          # same | bf16 | fp16 | fp32 | w8a8: the towers + projector's
    compile: bool = False                               # Compiled towers + decode step (warmed up before serving)
    device: str = "auto"                                # auto (cuda if available) | cpu | cuda | cuda:N
    threads: int = 0                                    # torch CPU threads (0: torch's default, one per core)

    center_crop: Optional[bool] = None                  # Centre crop of area 0.9 (default: the checkpoint's setting)
    execute_steps: Optional[int] = None                 # Actions per chunk to execute (default: the checkpoint's)
    max_batch_size: int = 8                             # Concurrent requests are micro-batched up to this size
    max_body_bytes: int = 20 * 1024 * 1024              # Larger request bodies get 413
    max_image_side: int = 2048                          # Larger images get 413
    request_timeout_s: float = 60.0                     # A request waiting longer for its action gets 504
    warmup: bool = True                                 # Run one prediction before accepting requests
    log_level: str = "info"                             # uvicorn / server log level
    # fmt: on


def resolve_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def resolve_dtype(name: str, device: str) -> Any:
    import torch

    if name == "auto":
        return torch.bfloat16 if device.startswith("cuda") else torch.float32
    dtypes = {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32, W8A8: torch.float32}
    if name not in dtypes:
        raise ValueError(f"unknown dtype {name!r}; use one of {['auto', *dtypes]}")
    return dtypes[name]


def torch_dtype_name(model: Any) -> str:
    from prismatic.models.precision import part_precisions

    parts = part_precisions(model)
    return "bf16" if "bf16" in parts.values() else parts["llm"]


def load_policy(cfg: DeployConfig) -> Any:
    """Load the checkpoint (optionally quantized) and wrap it in a thread-safe :class:`Policy`."""
    from prismatic.models.checkpoint import load_checkpoint
    from prismatic.models.hub import display_name
    from prismatic.serving.policy import Policy

    if cfg.load_in_8bit and cfg.load_in_4bit:
        raise ValueError("pass at most one of --load_in_8bit and --load_in_4bit")
    if cfg.threads > 0:
        import torch

        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    if device.startswith("cuda"):
        from prismatic.util.cuda_setup import configure_cuda

        configure_cuda()  # TF32 for the fp32 paths, expandable allocator segments
    dtype = resolve_dtype(cfg.dtype, device)
    w8a8 = W8A8 in (cfg.dtype, cfg.vision_dtype)
    if w8a8 and (cfg.load_in_8bit or cfg.load_in_4bit or device != "cpu"):
        raise ValueError("w8a8 is the CPU's int8 path for unquantized checkpoints: drop --load_in_8bit/4bit, or use "
                         "--device cpu (on a GPU, bitsandbytes --load_in_8bit / --load_in_4bit quantize)")
    if cfg.vision_dtype != "same" and (cfg.load_in_8bit or cfg.load_in_4bit):
        raise ValueError("--vision_dtype applies to unquantized models; drop it or --load_in_8bit/4bit")
    model, processor = load_checkpoint(
        cfg.openvla_path, dtype=dtype, device=device, load_in_8bit=cfg.load_in_8bit, load_in_4bit=cfg.load_in_4bit
    )
    if cfg.vision_dtype != "same" or w8a8:
        from prismatic.models.precision import set_precision

        vision = cfg.vision_dtype if cfg.vision_dtype != "same" else cfg.dtype if cfg.dtype == W8A8 else None
        set_precision(model, vision=vision, llm=W8A8 if cfg.dtype == W8A8 else None)
    if w8a8:
        from prismatic.models.precision import cpu_int8_report

        fast, line = cpu_int8_report()
        (logger.info if fast else logger.warning)(line)
    if device == "cpu" and torch_dtype_name(model) == "bf16":
        from prismatic.models.precision import cpu_bf16_report

        fast, line = cpu_bf16_report()
        (logger.info if fast else logger.warning)(line)
    policy = Policy(model, processor, center_crop=cfg.center_crop, execute_steps=cfg.execute_steps,
                    max_batch_size=cfg.max_batch_size, name=display_name(cfg.openvla_path), compile=cfg.compile)
    settings = policy.settings
    logger.info("policy settings%s: cameras %s, center crop %s, chunk %d (execute %d), default unnorm_key %s",
                "" if model.has_policy_settings else " (none saved: the release's defaults)", settings.camera_names,
                settings.center_crop, settings.action_chunk, settings.execute_steps, settings.unnorm_key)
    if cfg.warmup:
        logger.info("warm-up prediction took %.2f s", policy.warmup())
    return policy


def build_app(cfg: DeployConfig, policy: Any = None) -> Any:
    """The FastAPI app for ``cfg`` (loading the policy unless one is given)."""
    from prismatic.serving.app import create_app

    api_key = cfg.api_key or os.environ.get(API_KEY_ENV) or None
    return create_app(policy if policy is not None else load_policy(cfg), api_key=api_key,
                      max_body_bytes=cfg.max_body_bytes, max_image_side=cfg.max_image_side,
                      request_timeout_s=cfg.request_timeout_s)


def expand_bare_flags(argv: Sequence[str], config_class: type = DeployConfig) -> list[str]:
    """``--flag`` for a boolean field, with no value after it, becomes ``--flag=true`` (draccus wants a value)."""
    bools = {f.name for f in dataclasses.fields(config_class) if f.type in (bool, "bool", "Optional[bool]")}
    out = []
    for i, arg in enumerate(argv):
        name = arg[2:] if arg.startswith("--") else None
        following = argv[i + 1] if i + 1 < len(argv) else None
        if name in bools and (following is None or following.startswith("--")):
            out.append(f"--{name}=true")
        else:
            out.append(arg)
    return out


def parse_config(argv: Sequence[str] | None = None) -> DeployConfig:
    return draccus.parse(config_class=DeployConfig, args=expand_bare_flags(sys.argv[1:] if argv is None else argv))


def main(argv: Sequence[str] | None = None) -> None:
    import uvicorn

    cfg = parse_config(argv)
    logging.basicConfig(level=cfg.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        app = build_app(cfg)
    except (FileNotFoundError, ValueError) as exc:  # a wrong path or flag: say so without a traceback
        sys.exit(f"deploy.py: {exc}")
    if cfg.host not in LOOPBACK_HOSTS and not (cfg.api_key or os.environ.get(API_KEY_ENV)):
        logger.warning("binding %s without an API key: anyone who can reach this address can drive the robot",
                       cfg.host)
    meta = app.state.policy.metadata()
    logger.info("serving %s (%s on %s, keys %s) at http://%s:%d", meta["model"], meta["precision"], meta["device"],
                meta["unnorm_keys"], cfg.host, cfg.port)
    uvicorn.run(app, host=cfg.host, port=cfg.port, log_level=cfg.log_level)

