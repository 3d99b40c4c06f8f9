"""The evaluation harness: batched held-out episodes, baselines, videos, results JSON, table, training curves."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from prismatic.eval.metaworld.evaluate import evaluate, format_results_table, plot_training_curves
from prismatic.eval.metaworld.experts import ExpertPolicy, RandomPolicy


class _RecordingExpert(ExpertPolicy):
    """The expert, recording the batches the harness asks it for."""

    def __init__(self) -> None:
        super().__init__()
        self.batches: list[tuple] = []

    def act_batch(self, images: list[np.ndarray], instructions: list[str], sim_states: np.ndarray) -> np.ndarray:
        self.batches.append((len(images), images[0].shape, images[0].dtype, set(instructions), sim_states.shape))
        return super().act_batch(images, instructions, sim_states)


def test_expert_succeeds_and_random_fails_with_videos_and_json(tmp_path: Path) -> None:
    policy = _RecordingExpert()
    expert = evaluate(policy, ["reach-v3"], episodes_per_task=2, n_parallel_envs=2,
                      video_dir=tmp_path / "videos", results_path=tmp_path / "expert.json", progress=False)
    assert policy.batches[0] == (2, (128, 128, 3), np.uint8, {"reach the goal"}, (2, 39))  # lockstep batch of 2
    reach = expert["tasks"]["reach-v3"]
    assert reach["success_rate"] == 1.0 and reach["episodes"] == 2 and expert["mean_success_rate"] == 1.0
    assert sorted(o["goal_index"] for o in reach["per_episode"]) == [0, 1]  # distinct held-out goals
    assert 0 < reach["mean_episode_length"] < reach["max_steps"]
    (gif,) = map(Path, reach["videos"])  # the first success to finish; there is no failure to show
    assert gif.name in {"reach-v3_ep00_success.gif", "reach-v3_ep01_success.gif"} and Image.open(gif).n_frames > 10
    assert json.loads((tmp_path / "expert.json").read_text())["tasks"]["reach-v3"]["successes"] == 2

    random = evaluate(RandomPolicy(seed=0), ["reach-v3"], episodes_per_task=2, max_steps=15, n_parallel_envs=1,
                      video_dir=tmp_path / "random_videos", progress=False)
    assert random["tasks"]["reach-v3"]["success_rate"] == 0.0
    (gif,) = map(Path, random["tasks"]["reach-v3"]["videos"])  # one failure, the first
    assert gif.name == "reach-v3_ep00_failure.gif" and Image.open(gif).n_frames > 10
    assert random["tasks"]["reach-v3"]["mean_episode_length"] == 15

    table = format_results_table({"expert": expert, "random": random})
    assert "| task | expert | random |" in table and "reach-v3" in table and "100%" in table and "**mean**" in table


def test_plot_training_curves(tmp_path: Path) -> None:
    lines = [{"step": s, "loss": 3.0 / (s + 1), "action_accuracy": s / 10} for s in range(10)] + [{"eval": 1}]
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("\n".join(json.dumps(line) for line in lines) + "\n")
    out = plot_training_curves(metrics, tmp_path / "plots" / "curves.png")
    assert Image.open(out).size[0] > 300
