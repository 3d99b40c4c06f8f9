"""Write and read checkpoint directories in the released ``openvla/openvla-7b`` layout (SPEC §4).

Writing goes to a temporary sibling directory that is renamed into place only when complete, so an interrupted
export never leaves a half-written checkpoint under the final name.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch

from prismatic.models.hub import resolve_checkpoint
from prismatic.models.modeling_prismatic import OpenVLAForActionPrediction
from prismatic.models.processing_prismatic import PrismaticProcessor
from prismatic.util.progress import transformers_bars_on_a_terminal_only
from prismatic.vla.policy_settings import PolicySettings

REQUIRED_FILES = ("config.json", "preprocessor_config.json", "tokenizer_config.json")
STATISTICS_FILE = "dataset_statistics.json"


def save_checkpoint(
    model: OpenVLAForActionPrediction,
    processor: PrismaticProcessor,
    out_dir: str | os.PathLike,
    max_shard_size: str | int = "5GB",
    overwrite: bool = False,
    policy_settings: PolicySettings | None = None,
) -> Path:
    """Save model, processor, tokenizer and ``dataset_statistics.json``; returns the final directory.

    ``policy_settings.json`` is written from ``policy_settings`` (checked against the model's config), else from
    the model's own when it has loaded or been given some; a released checkpoint re-saved stays without one.
    """
    if policy_settings is not None:
        model.policy_settings = policy_settings  # refused here, before anything is written, if it contradicts
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        with transformers_bars_on_a_terminal_only():
            model.save_pretrained(tmp, max_shard_size=max_shard_size)
        processor.save_pretrained(tmp)
        (tmp / STATISTICS_FILE).write_text(json.dumps(model.norm_stats, indent=2) + "\n")
        if model.has_policy_settings:
            model.policy_settings.save(tmp)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def check_checkpoint_dir(path: str | os.PathLike) -> Path:
    """The local checkpoint directory for ``path`` -- a directory or a hub id such as ``openvla/openvla-7b``
    (:func:`prismatic.models.hub.resolve_checkpoint`: the local cache first) -- or a clear error when it is not
    one in the released layout."""
    path = resolve_checkpoint(path)
    if not path.is_dir():
        raise FileNotFoundError(f"checkpoint directory {str(path)!r} does not exist")
    missing = [f for f in REQUIRED_FILES if not (path / f).is_file()]
    has_weights = (path / "model.safetensors").is_file() or (path / "model.safetensors.index.json").is_file()
    if missing or not has_weights:
        weights = [] if has_weights else ["model.safetensors (or model.safetensors.index.json + shards)"]
        raise FileNotFoundError(
            f"{path} is not an OpenVLA checkpoint directory: missing {missing + weights}; "
            f"export one with scripts/export_hf.py or download the released layout"
        )
    return path


def load_checkpoint(
    path: str | os.PathLike,
    dtype: torch.dtype | None = None,
    device: str | torch.device = "cpu",
    load_in_8bit: bool = False,
    load_in_4bit: bool = False,
    **kwargs: Any,
) -> tuple[OpenVLAForActionPrediction, PrismaticProcessor]:
    """Model and processor from a released-layout directory or hub id. ``dataset_statistics.json``, when present, takes
    precedence over the ``norm_stats`` in ``config.json`` (the release keeps both; fine-tuning updates the file).
    ``policy_settings.json``, when present, reaches both (``model.policy_settings``, ``processor.policy_settings``).

    ``load_in_8bit`` / ``load_in_4bit`` quantize the linear layers with bitsandbytes while loading (LLM.int8 / NF4;
    the LM head stays unquantized), on CUDA or on the CPU; see :func:`quantization_kwargs`.
    """
    path = check_checkpoint_dir(path)
    if load_in_8bit or load_in_4bit:
        kwargs = {**quantization_kwargs(path, dtype, device, load_in_8bit, load_in_4bit), **kwargs}
    with transformers_bars_on_a_terminal_only():
        model = OpenVLAForActionPrediction.from_pretrained(path, dtype=dtype, **kwargs)
    if load_in_4bit and torch.device(device).type == "cpu":
        disable_unsupported_cpu_4bit_kernels(model)
    stats_file = path / STATISTICS_FILE
    if stats_file.is_file():
        model.norm_stats = json.loads(stats_file.read_text())
        model.config.norm_stats = model.norm_stats
    if "device_map" not in kwargs and "quantization_config" not in kwargs:
        model = model.to(device)
    processor = PrismaticProcessor.from_pretrained(path)
    return model.eval(), processor


# === Quantized loading (bitsandbytes) ===
#: The NF4 block size (bitsandbytes' default); the CPU's packed 4-bit kernel needs ``in_features`` divisible by it.
BNB_4BIT_BLOCKSIZE = 64
#: The CPU's packed (AVX512-BF16) 4-bit kernel works on blocks of 32 output features.
BNB_CPU_PACK_BLOCK_N = 32


class _DropBnbCastNotice(logging.Filter):
    """bitsandbytes logs "MatMul8bitLt: inputs will be cast ..." on *every* int8 matmul with non-fp16 inputs."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "inputs will be cast" not in record.getMessage()


_DROP_BNB_CAST_NOTICE = _DropBnbCastNotice()


def quantization_kwargs(
    path: str | os.PathLike, dtype: torch.dtype | None, device: str | torch.device, load_in_8bit: bool,
    load_in_4bit: bool,
) -> dict[str, Any]:
    """``from_pretrained`` arguments for bitsandbytes 8-bit or 4-bit (NF4) loading onto ``device``.

    The compute dtype is ``dtype`` (fp32 when None). On the CPU, linear layers with an odd ``in_features`` stay
    unquantized in 4-bit: bitsandbytes' CPU kernels don't take them, and its fallback compiles a kernel per shape
    with ``torch.compile`` (minutes). Every other linear layer but the LM head is quantized, as with the default settings.
    """
    from transformers import BitsAndBytesConfig

    if load_in_8bit and load_in_4bit:
        raise ValueError("pass at most one of load_in_8bit and load_in_4bit")
    device = torch.device(device)
    if load_in_8bit:
        logging.getLogger("bitsandbytes.autograd._functions").addFilter(_DROP_BNB_CAST_NOTICE)  # idempotent
        config = BitsAndBytesConfig(load_in_8bit=True)
    else:
        skip = None
        if device.type == "cpu":
            skip = _cpu_4bit_skip_modules(path)
        config = BitsAndBytesConfig(
            load_in_4bit=True, bnb_4bit_quant_type="nf4", bnb_4bit_compute_dtype=dtype or torch.float32,
            llm_int8_skip_modules=skip,
        )
    device_map: Any = "cpu" if device.type == "cpu" else {"": str(device) if device.index is not None else 0}
    return {"quantization_config": config, "device_map": device_map}


def _cpu_4bit_skip_modules(path: str | os.PathLike) -> list[str]:
    """Names of the modules to keep unquantized in CPU 4-bit: the LM head and linears with odd ``in_features``."""
    from prismatic.models.configuration_prismatic import OpenVLAConfig

    config = OpenVLAConfig.from_pretrained(path)
    with torch.device("meta"):
        skeleton = OpenVLAForActionPrediction(config)
    head = skeleton.get_output_embeddings()
    names = [n for n, m in skeleton.named_modules() if m is head]
    names += [n for n, m in skeleton.named_modules() if isinstance(m, torch.nn.Linear) and m.in_features % 2]
    return names


def disable_unsupported_cpu_4bit_kernels(model: torch.nn.Module) -> int:
    """Route 4-bit layers the CPU's packed kernel can't take through bitsandbytes' generic kernel instead.

    bitsandbytes 0.50 repacks every ``Linear4bit`` for its AVX512-BF16 kernel on the first CPU forward and fails
    (an assertion, or a reshape error) when ``out_features`` is not a multiple of 32 or ``in_features`` of the block
    size, e.g. SigLIP-so400m's 4304-wide MLP. Returns the number of layers changed.
    """
    import bitsandbytes as bnb

    changed = 0
    for module in model.modules():
        if isinstance(module, bnb.nn.Linear4bit) and getattr(module, "support_avx512bf16_for_cpu", False):
            state = getattr(module.weight, "quant_state", None)
            blocksize = getattr(state, "blocksize", BNB_4BIT_BLOCKSIZE)
            if module.out_features % BNB_CPU_PACK_BLOCK_N or module.in_features % blocksize:
                module.support_avx512bf16_for_cpu = False
                changed += 1
    return changed
