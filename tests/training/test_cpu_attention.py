"""Attention in fp32 inside a bf16 CPU forward: the same numbers as an fp32 attention on the bf16 inputs, in the
caller's dtype, with gradients; everything else untouched; and the trainer's bf16 step trains as fp32 does."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from prismatic.conf.vla import VLAConfig
from prismatic.training.cpu_attention import FullPrecisionAttention
from training.accumulation_worker import train_on_samples


def _qkv(dtype: torch.dtype = torch.bfloat16) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return [torch.randn(4, 2, 37, 16, generator=g).to(dtype).requires_grad_() for _ in range(3)]


def test_attention_under_bf16_autocast_is_fp32_attention_of_the_bf16_inputs() -> None:
    q, k, v = _qkv()
    mask = torch.zeros(4, 1, 37, 37)
    mask[..., 30:] = float("-inf")  # an additive mask, as the parallel heads pass
    with torch.autocast("cpu", dtype=torch.bfloat16), FullPrecisionAttention():
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        plain = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    reference = F.scaled_dot_product_attention(q.float(), k.float(), v.float(), attn_mask=mask)
    assert out.dtype == torch.bfloat16
    assert torch.equal(out, reference.to(torch.bfloat16))
    assert (plain.float() - reference).abs().mean() > (out.float() - reference).abs().mean()  # bf16's kernel differs

    out.float().square().sum().backward()
    grads = [t.grad.clone() for t in (q, k, v)]
    for t in (q, k, v):
        t.grad = None
    reference.square().sum().backward()
    for g, t in zip(grads, (q, k, v)):
        assert g.dtype == torch.bfloat16
        torch.testing.assert_close(g.float(), t.grad.float(), atol=0.05, rtol=0.02)


def test_fp32_attention_bool_masks_and_other_calls_pass_through_unchanged() -> None:
    q, k, v = _qkv(torch.float32)
    causal = torch.ones(37, 37, dtype=torch.bool).tril()
    with FullPrecisionAttention():
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=causal)
        summed = torch.add(q, k)
    assert torch.equal(out, F.scaled_dot_product_attention(q, k, v, attn_mask=causal))
    assert torch.equal(summed, q + k)
    qb, kb, vb = _qkv()  # bf16 tensors outside autocast: computed in fp32, returned in bf16
    with FullPrecisionAttention():
        out = F.scaled_dot_product_attention(qb, kb, vb, is_causal=True)
    assert out.dtype == torch.bfloat16
    assert torch.equal(out, F.scaled_dot_product_attention(qb.float(), kb.float(), vb.float(),
                                                           is_causal=True).bfloat16())


def _ten_steps(mixed_precision: bool) -> list[float]:
    losses, model = train_on_samples(10, mixed_precision=mixed_precision)
    assert all(p.dtype == torch.float32 for p in model.parameters())  # fp32 master weights either way
    return losses


def test_the_bf16_cpu_step_trains_as_the_fp32_step() -> None:
    fp32, bf16 = _ten_steps(False), _ten_steps(True)
    assert fp32[-1] < fp32[0] - 0.5
    assert max(abs(a - b) for a, b in zip(fp32, bf16)) < 0.05, (fp32, bf16)
    assert fp32 != bf16  # it did run in bf16


def test_a_cpu_without_bf16_units_trains_in_fp32_unless_forced(monkeypatch) -> None:
    import dataclasses

    from prismatic.training import train
    from prismatic.training.distributed import DistributedContext

    cpu = DistributedContext(0, 0, 1, torch.device("cpu"))
    bf16 = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), enable_mixed_precision_training=True)
    fp32 = dataclasses.replace(bf16, enable_mixed_precision_training=False)
    monkeypatch.setattr(train, "cpu_bf16_report", lambda: (False, "bf16 on this CPU: slow"))
    assert not train.mixed_precision(bf16, train.TrainConfig(), cpu)
    assert train.mixed_precision(bf16, train.TrainConfig(force_cpu_bf16=True), cpu)
    assert not train.mixed_precision(fp32, train.TrainConfig(force_cpu_bf16=True), cpu)
    monkeypatch.setattr(train, "cpu_bf16_report", lambda: (True, "bf16 on this CPU: fast"))
    assert train.mixed_precision(bf16, train.TrainConfig(), cpu)
    gpu = DistributedContext(0, 0, 1, torch.device("cuda", 0))
    monkeypatch.setattr(train, "cpu_bf16_report", lambda: (False, "bf16 on this CPU: slow"))
    assert train.mixed_precision(bf16, train.TrainConfig(), gpu)  # a GPU is not asked about the CPU
