"""The evaluation harness: batched held-out episodes, baselines, videos, results JSON, table, training curves, and
the optional inputs (wrist frames, robot state) passed only to a policy that asks for them."""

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


class _CountingPolicy:
    """Answers ``K``-step chunks of zeros and records what each call was given; asks for the inputs it is told to."""

    def __init__(self, needs_wrist: bool = False, needs_proprio: bool = False, chunk: int = 1) -> None:
        self.needs_wrist, self.needs_proprio, self.chunk = needs_wrist, needs_proprio, chunk
        self.calls: list[dict] = []

    def act_batch(self, images: list[np.ndarray], instructions: list[str], **inputs) -> np.ndarray:
        self.calls.append({"images": images, **inputs})
        actions = np.zeros((len(images), self.chunk, 4), np.float32)
        return actions[:, 0] if self.chunk == 1 else actions


def test_wrist_frames_and_states_go_only_to_a_policy_that_asks() -> None:
    plain = _CountingPolicy()
    evaluate(plain, ["reach-v3"], episodes_per_task=2, max_steps=3, n_parallel_envs=2, progress=False)
    assert len(plain.calls) == 3 and all(set(c) == {"images"} for c in plain.calls)

    both = _CountingPolicy(needs_wrist=True, needs_proprio=True)
    evaluate(both, ["reach-v3"], episodes_per_task=2, max_steps=3, n_parallel_envs=2, progress=False)
    assert len(both.calls) == 3
    for call in both.calls:
        assert set(call) == {"images", "wrist_images", "proprios"}
        assert len(call["wrist_images"]) == len(call["images"]) == 2
        for image, wrist in zip(call["images"], call["wrist_images"]):
            assert wrist.shape == image.shape == (128, 128, 3) and wrist.dtype == np.uint8
            assert not np.array_equal(wrist, image)
        assert call["proprios"].shape == (2, 4) and call["proprios"].dtype == np.float32
    first, last = both.calls[0]["proprios"], both.calls[-1]["proprios"]
    assert np.all((first[:, 3] >= 0) & (first[:, 3] <= 1)) and not np.array_equal(first, last)  # the state moves

    only_state = _CountingPolicy(needs_proprio=True)
    evaluate(only_state, ["reach-v3"], episodes_per_task=1, max_steps=2, n_parallel_envs=1, progress=False)
    assert all(set(c) == {"images", "proprios"} for c in only_state.calls)


def test_chunks_with_the_optional_inputs_run_open_loop(tmp_path: Path) -> None:
    """4-action chunks, 2 executed per query: a 5-step episode asks 3 times, with the wrist view in the video."""
    policy = _CountingPolicy(needs_wrist=True, needs_proprio=True, chunk=4)
    result = evaluate(policy, ["reach-v3"], episodes_per_task=1, max_steps=5, n_parallel_envs=1, progress=False,
                      execute_steps=2, video_dir=tmp_path)
    assert len(policy.calls) == 3 and result["tasks"]["reach-v3"]["mean_episode_length"] == 5
    (gif,) = map(Path, result["tasks"]["reach-v3"]["videos"])
    assert Image.open(gif).size == (256, 128)  # the primary view, the wrist view to its right


def test_plot_training_curves(tmp_path: Path) -> None:
    lines = [{"step": s, "loss": 3.0 / (s + 1), "action_accuracy": s / 10} for s in range(10)] + [{"eval": 1}]
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("\n".join(json.dumps(line) for line in lines) + "\n")
    out = plot_training_curves(metrics, tmp_path / "plots" / "curves.png")
    assert Image.open(out).size[0] > 300


class _Unrendered(ExpertPolicy):
    """The expert, recording what the harness gives it for ``images`` (it asks for no frames)."""

    def __init__(self, needs_image: bool) -> None:
        super().__init__()
        self.needs_image, self.images = needs_image, []

    def act_batch(self, images: list, instructions: list[str], sim_states: np.ndarray) -> np.ndarray:
        self.images.extend(images)
        return super().act_batch(images, instructions, sim_states)


def test_policies_that_read_no_pixels_get_no_frames_and_the_same_episodes() -> None:
    """The baselines skip rendering (``needs_image = False``): the same episodes, step for step, as when rendered."""
    assert ExpertPolicy.needs_image is False and RandomPolicy.needs_image is False
    runs = {}
    for needs_image in (True, False):
        policy = _Unrendered(needs_image)
        runs[needs_image] = evaluate(policy, ["reach-v3"], episodes_per_task=2, n_parallel_envs=2,
                                     progress=False)["tasks"]["reach-v3"]["per_episode"]
        if needs_image:
            assert all(image.shape == (128, 128, 3) for image in policy.images)
        else:
            assert policy.images and all(image is None for image in policy.images)
    assert runs[True] == runs[False] and all(r["success"] for r in runs[True])

    class _RenderedRandom(RandomPolicy):
        needs_image = True

    rendered = evaluate(_RenderedRandom(seed=3), ["reach-v3"], episodes_per_task=2, max_steps=15, progress=False)
    plain = evaluate(RandomPolicy(seed=3), ["reach-v3"], episodes_per_task=2, max_steps=15, progress=False)
    assert rendered["tasks"]["reach-v3"]["per_episode"] == plain["tasks"]["reach-v3"]["per_episode"]
