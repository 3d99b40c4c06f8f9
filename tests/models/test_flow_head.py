"""The flow-matching head: its loss is pi0's on the draws it made, its times lean to the noisy end, its integration
takes the configured steps from seeded noise, and trained on one sample it integrates to that sample's chunk."""

from __future__ import annotations

import pytest
import torch

from prismatic.models.action_heads import FlowMatchingHead

K, D, H = 4, 3, 16


def _head(steps: int = 10) -> FlowMatchingHead:
    torch.manual_seed(0)
    return FlowMatchingHead(K, D, H, steps=steps, width=32)


def test_the_loss_is_the_squared_error_to_the_velocity_from_noise_to_the_target() -> None:
    head = _head()
    hidden = torch.randn(2, K * D, H)
    target = torch.rand(2, K * D) * 2 - 1
    torch.manual_seed(123)
    loss, out = head.loss(hidden, {"actions": target}, None)
    torch.manual_seed(123)  # the same draws, in the head's order: noise, then one time per sample
    a = target.view(2, K, D)
    noise = torch.randn_like(a)
    t = torch.distributions.Beta(torch.tensor(1.5), torch.tensor(1.0)).sample((2,)) * 0.999 + 0.001
    x = t[:, None, None] * noise + (1 - t[:, None, None]) * a
    v = head.velocity(head.conditions(hidden), x, t)
    torch.testing.assert_close(loss, (v - (noise - a)).square().mean())
    torch.testing.assert_close(out["actions"], (x - t[:, None, None] * v).detach())
    summed, _ = head.loss(hidden, {"actions": target}, torch.tensor(1.0))  # num_items divides the sum
    assert summed.item() > loss.item() * 2 * K * D * 0.2


def test_times_lean_to_the_noisy_end() -> None:
    head = _head()
    hidden, target = torch.zeros(4096, K * D, H), torch.zeros(4096, K * D)
    captured = {}
    original = head.velocity

    def spy(conditions, x, t):
        captured["t"] = t
        return original(conditions, x, t)

    head.velocity = spy
    head.loss(hidden, {"actions": target}, None)
    t = captured["t"]
    assert 0.001 <= t.min() and t.max() <= 1.0
    assert abs(t.mean().item() - (0.999 * 0.6 + 0.001)) < 0.02  # Beta(1.5, 1) has mean 0.6
    assert (t > 0.5).float().mean() > 0.6


def test_inference_takes_the_configured_steps_from_seeded_noise() -> None:
    head = _head(steps=7)
    calls = []
    original = head.velocity
    head.velocity = lambda c, x, t: (calls.append(float(t[0])), original(c, x, t))[1]
    hidden = torch.randn(2, K * D, H)
    first = head.predict(hidden)["actions"]
    assert len(calls) == 7 and calls[0] == 1.0 and abs(calls[-1] - 1 / 7) < 1e-6
    assert first.shape == (2, K, D) and first.abs().max() <= 1
    torch.manual_seed(999)  # the global generator does not matter
    torch.testing.assert_close(head.predict(hidden)["actions"], first)


def test_trained_on_one_sample_it_integrates_to_that_chunk() -> None:
    head = _head(steps=10)
    hidden = torch.randn(1, K * D, H)
    target = torch.linspace(-0.8, 0.8, K * D)[None]
    optimizer = torch.optim.Adam(head.parameters(), lr=3e-3)
    for _ in range(600):
        loss, _ = head.loss(hidden.expand(64, -1, -1), {"actions": target.expand(64, -1)}, None)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        chunk = head.predict(hidden)["actions"]
    error = (chunk.view(1, -1) - target).abs().max().item()
    assert error < 0.1, error
    start = FlowMatchingHead(K, D, H, steps=10, width=32).predict(hidden)["actions"]
    assert (start.view(1, -1) - target).abs().max().item() > 3 * error  # an untrained field does not get there


def _prefix_head() -> FlowMatchingHead:
    torch.manual_seed(0)
    return FlowMatchingHead(K, D, H, steps=10, width=32, context="prefix")


def test_the_prefix_head_reads_the_prefix_not_the_slots_nor_the_masked_positions() -> None:
    head = _prefix_head()
    states, mask = torch.randn(2, 9, H), torch.ones(2, 9, dtype=torch.bool)
    mask[:, -3:] = False  # e.g. the placeholders and padding
    hidden = torch.randn(2, K * D, H)
    first = head.predict(hidden, (states, mask))["actions"]
    torch.testing.assert_close(head.predict(torch.randn_like(hidden), (states, mask))["actions"], first)
    moved = states.clone()
    moved[:, -3:] = torch.randn(2, 3, H) * 3  # not a constant shift: the LayerNorm would remove that
    torch.testing.assert_close(head.predict(hidden, (moved, mask))["actions"], first)
    moved[:, 0] = torch.randn(2, H) * 3
    assert not torch.allclose(head.predict(hidden, (moved, mask))["actions"], first)
    with pytest.raises(ValueError, match="context"):
        head.predict(hidden)
    with pytest.raises(ValueError, match="flow_context"):
        FlowMatchingHead(K, D, H, context="patches")


def test_the_prefix_head_trained_on_one_sample_integrates_to_that_chunk() -> None:
    head = _prefix_head()
    context = (torch.randn(1, 9, H), torch.ones(1, 9, dtype=torch.bool))
    hidden = torch.randn(1, K * D, H)
    target = torch.linspace(-0.8, 0.8, K * D)[None]
    optimizer = torch.optim.Adam(head.parameters(), lr=3e-3)
    wide = (context[0].expand(64, -1, -1), context[1].expand(64, -1))
    for _ in range(600):
        loss, _ = head.loss(hidden.expand(64, -1, -1), {"actions": target.expand(64, -1)}, None, context=wide)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        chunk = head.predict(hidden, context)["actions"]
    assert (chunk.view(1, -1) - target).abs().max().item() < 0.1
