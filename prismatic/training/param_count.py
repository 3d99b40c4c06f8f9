"""Total and trainable parameter counts of a named model under a training stage, built on the ``meta`` device
(no memory for weights, so the 7B configs count in seconds). Command line: ``scripts/count_params.py``."""

from __future__ import annotations

from prismatic.conf.models import ModelConfig
from prismatic.models.action_heads import HEADS_WITH_ACTION_DIM, PARALLEL_HEADS
from prismatic.models.materialize import build_vla, vla_config
from prismatic.training.stages import LoRAConfig, apply_stage, count_parameters


def count(model_id: str, strategy: str, lora_rank: int = 32, head: str = "tokens", action_chunk: int = 1,
          action_dim: int = 7) -> dict[str, object]:
    parallel = head in PARALLEL_HEADS  # tokens and fast decode with the LM head: no parameters of their own
    config = vla_config(ModelConfig.named(model_id), action_head=head, action_chunk=action_chunk,
                        action_dim=action_dim if head in HEADS_WITH_ACTION_DIM else None)
    model = build_vla(config, device="meta")
    head_params = sum(p.numel() for p in model.action_head.parameters()) if parallel else 0
    model = apply_stage(model, strategy, LoRAConfig(rank=lora_rank))
    total, trainable = count_parameters(model)
    out: dict[str, object] = {"model": model_id, "strategy": strategy, "total_params": total, "trainable_params": trainable}
    if strategy == "lora":
        out["lora_rank"] = lora_rank
    if head != "tokens":
        out.update(head=head, action_chunk=action_chunk, head_params=head_params)
    return out
