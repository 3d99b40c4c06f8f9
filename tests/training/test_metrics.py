import numpy as np
import torch

from prismatic.training.metrics import action_metrics
from prismatic.vla.action_tokenizer import ActionTokenizer


def test_accuracy_and_l1_on_action_positions_only() -> None:
    tok = ActionTokenizer(1280)
    # labels: [prompt, prompt, a1, a2, eos]; logits at t predict labels[t + 1]
    labels = torch.tensor([[-100, -100, 1100, 1200, 2], [-100, -100, 1100, 1250, 2]])
    preds = torch.tensor([[0, 1100, 1201, 2, 0], [0, 1100, 1250, 7, 0]])  # row 0: one of two action tokens right
    logits = torch.nn.functional.one_hot(preds, 1344).float()
    out = action_metrics(logits, labels, tok, ["a", "b"])
    assert out["action_accuracy"] == 0.75
    l1 = np.abs(tok.decode(np.array([1201])) - tok.decode(np.array([1200])))[0] / 4
    assert abs(out["l1_loss"] - l1) < 1e-7
    assert out["a/action_accuracy"] == 0.5 and out["b/action_accuracy"] == 1.0 and out["b/l1_loss"] == 0.0


def test_a_parallel_head_logs_the_l1_of_each_chunk_step() -> None:
    from prismatic.training.metrics import ActionMetrics

    tok = ActionTokenizer(1280)
    chunk, dim = 3, 2
    targets = torch.zeros(2, chunk, dim, dtype=torch.float64)  # normalized targets: all 0
    labels = torch.as_tensor(tok.encode(targets.numpy().reshape(2, -1)))
    # predictions off by 0.1 at step 0, 0.2 at step 1, 0.3 at step 2 (both samples, both dims)
    predicted = targets + torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)[None, :, None]
    metrics = ActionMetrics(["a", "b"], tok, torch.device("cpu"), action_chunk=chunk)
    metrics.add_parallel({"actions": predicted.float()}, labels, torch.tensor([0, 1]))
    out = metrics.reduce(across_ranks=False)
    centre = float(tok.decode(labels[:1, :1].numpy())[0, 0])  # the target bin's centre, not exactly 0
    for k, err in enumerate([0.1, 0.2, 0.3]):
        assert abs(out[f"l1_loss/step_{k}"] - abs(err - centre)) < 1e-6
    assert abs(out["l1_loss"] - np.mean([abs(e - centre) for e in (0.1, 0.2, 0.3)])) < 1e-6
    assert out["a/samples"] == 1 and out["b/samples"] == 1


def test_fast_ids_count_accuracy_per_id_and_l1_per_action_element() -> None:
    """FAST: accuracy over the target's FAST ids; L1 between the teacher-forced prediction's decoded chunk and the
    target's, per element of the K x D chunk (one FAST id stands for several elements)."""
    from prismatic.training.metrics import ActionMetrics
    from prismatic.vla.fast_tokenizer import FastActionIds, FastTokenizer

    rng = np.random.default_rng(0)
    chunks = [np.clip(rng.normal(0, 0.3, (2, 3)), -1, 1) for _ in range(200)]
    ids = FastActionIds(FastTokenizer.train(chunks, 2, 3, vocab_size=120), 1280)
    target, other = chunks[0], chunks[1]
    tgt, alt = ids.encode(target).tolist(), ids.encode(other).tolist()
    n = len(tgt)
    labels = torch.tensor([[-100, -100] + tgt + [2]])
    right = torch.tensor([[0] + tgt + [2, 0]])  # position t predicts label t + 1
    wrong = torch.tensor([[0] + (alt + tgt)[:n] + [2, 0]])
    metrics = ActionMetrics(["a"], ids, torch.device("cpu"), action_chunk=2)
    metrics.add(torch.nn.functional.one_hot(right, 1344).float(), labels, torch.tensor([0]))
    out = metrics.reduce(across_ranks=False)
    assert out["action_accuracy"] == 1.0 and out["l1_loss"] == 0.0
    metrics.add(torch.nn.functional.one_hot(wrong, 1344).float(), labels, torch.tensor([0]))
    out = metrics.reduce(across_ranks=False)
    decoded = ids.decode_one(np.array((alt + tgt)[:n]))[0]
    expected = np.abs(decoded - ids.decode_one(np.array(tgt))[0])
    assert abs(out["l1_loss"] - expected.mean()) < 1e-9
    assert abs(out["l1_loss/step_1"] - expected[1].mean()) < 1e-9
    assert out["action_accuracy"] == np.mean(np.array((alt + tgt)[:n]) == np.array(tgt))
