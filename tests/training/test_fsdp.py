"""FSDP2 wrapping: activation checkpointing covers the LLM layers and the vision towers' blocks, and changes
memory, not numbers (one optimizer step equals the step without it)."""

from __future__ import annotations

import dataclasses

import torch
from timm.models.vision_transformer import VisionTransformer
from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

from prismatic.conf.vla import VLAConfig
from prismatic.training import distributed
from prismatic.training.fsdp import FSDPStrategy
from prismatic.training.metrics import ActionMetrics
from prismatic.training.model_init import build_sharded_model
from prismatic.training.optim import build_optimizer
from prismatic.training.train import optimizer_step
from prismatic.vla.datasets import PaddedCollatorForActionPrediction
from training.accumulation_worker import samples, train_on_samples


def one_step(checkpointing: bool) -> tuple[torch.nn.Module, dict[str, torch.Tensor]]:
    ctx = distributed.init_distributed()
    torch.manual_seed(0)
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), enable_gradient_checkpointing=checkpointing)
    strategy = FSDPStrategy(vla.train_strategy, False, True, checkpointing)
    model, processor, _ = build_sharded_model(vla, None, None, lambda m: strategy.shard(m, ctx.device, 1), ctx.device,
                                              True)
    batch = PaddedCollatorForActionPrediction(processor.tokenizer.model_max_length, processor.tokenizer.pad_token_id)(
        samples(model.action_tokenizer, processor))
    metrics = ActionMetrics(["ds_a", "ds_b"], model.action_tokenizer, ctx.device)
    batch["dataset_ids"] = metrics.dataset_ids(batch["dataset_names"])
    model.train()
    optimizer_step(model, build_optimizer(model, 1e-3, 0.0), [batch], metrics, strategy, ctx.device, 1.0, 1)
    return model, get_model_state_dict(model, options=StateDictOptions(full_state_dict=True, cpu_offload=True))


def test_activation_checkpointing_covers_the_towers_and_the_llm_and_keeps_the_step() -> None:
    model, with_ckpt = one_step(True)
    vits = [m for m in model.modules() if isinstance(m, VisionTransformer)]
    assert len(vits) == 2 and all(v.grad_checkpointing for v in vits)
    assert model.language_model.is_gradient_checkpointing
    _, without = one_step(False)
    worst = max((with_ckpt[k] - without[k]).abs().max().item() for k in with_ckpt)
    assert worst < 1e-6, worst


def test_bf16_mixed_precision_leaves_the_targets_the_state_and_the_token_count_in_fp32(tmp_path) -> None:
    """FSDP2's root would cast every float forward argument to bf16: the l1 head's targets, the state and the
    loss's divisor (259 supervised targets per rank here, which bf16 rounds to 260)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    from repo_scripts import free_port

    out = tmp_path / "mp.json"
    worker = Path(__file__).with_name("mixed_precision_worker.py")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(free_port()),
           str(worker), str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    seen = json.loads(out.read_text())
    assert seen["dtypes"] == {"pixel_values": "torch.float32", "actions": "torch.float32",
                              "proprio": "torch.float32", "num_items_in_batch": "torch.float32"}, seen
    assert seen["actions_exact"] and seen["proprio_exact"] and seen["num_items"] == 259.0, seen
    assert seen["loss"] > 0


def _twenty_steps(fsdp: bool) -> tuple[list[float], dict[str, torch.Tensor], torch.nn.Module]:
    losses, model = train_on_samples(20, fsdp=fsdp)
    return losses, get_model_state_dict(model, options=StateDictOptions(full_state_dict=True, cpu_offload=True)), model


def test_one_cpu_process_trains_a_plain_module_with_fsdp2s_losses_and_weights() -> None:
    from torch.distributed.fsdp import FSDPModule

    plain_losses, plain, plain_model = _twenty_steps(fsdp=False)
    fsdp_losses, sharded, fsdp_model = _twenty_steps(fsdp=True)
    assert not isinstance(plain_model, FSDPModule) and isinstance(fsdp_model, FSDPModule)
    assert not any(type(p).__name__ == "DTensor" for p in plain_model.parameters())
    assert plain_losses[-1] < plain_losses[0] - 0.5  # it learns
    assert max(abs(a - b) for a, b in zip(plain_losses, fsdp_losses)) < 1e-6, (plain_losses, fsdp_losses)
    worst = max((plain[k] - sharded[k]).abs().max().item() for k in plain)
    assert worst < 1e-6, worst
    assert FSDPStrategy().uses_fsdp(1, torch.device("cuda")) and FSDPStrategy().uses_fsdp(2, torch.device("cpu"))
