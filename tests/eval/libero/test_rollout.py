"""The release's episode on the real simulator, checked with scripted policies that record what they are given:
the 10 no-op steps, the step limit, initial state i for episode i, success = the environment's done, chunks
executed execute_steps at a time, and a killed evaluation resumed without counting an episode twice."""

from __future__ import annotations

import json
from typing import Any, Optional

import numpy as np
import pytest

from prismatic.eval.libero.evaluate import evaluate_suite
from prismatic.eval.libero.policy import NOOP_ACTION, resolve_protocol
from prismatic.eval.libero.rollout import run_episode
from prismatic.eval.libero.suites import MAX_STEPS, max_steps_for


class Recorder:
    """A scripted policy: answers ``chunks[query % len]`` and records every observation it is given."""

    def __init__(self, chunks: list[np.ndarray], unnorm_keys: Optional[list[str]] = None, wrist: bool = False,
                 proprio: bool = False, chunk: Optional[int] = None, stop_at_query: Optional[int] = None) -> None:
        self.chunks, self.unnorm_keys, self.needs_wrist, self.needs_proprio = chunks, unnorm_keys, wrist, proprio
        self.action_chunk, self.stop_at_query, self.calls = chunk, stop_at_query, []

    def act(self, image: np.ndarray, instruction: str, *, unnorm_key: Optional[str] = None,
            wrist_image: Optional[np.ndarray] = None, proprio: Optional[np.ndarray] = None) -> np.ndarray:
        if self.stop_at_query is not None and len(self.calls) == self.stop_at_query:
            raise KeyboardInterrupt  # as a kill in the middle of an episode
        self.calls.append({"image": image, "instruction": instruction, "unnorm_key": unnorm_key,
                           "wrist": wrist_image, "proprio": proprio})
        return self.chunks[(len(self.calls) - 1) % len(self.chunks)]


OPEN = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # model convention: 1 = open


def test_step_limits_are_the_release_s() -> None:
    assert MAX_STEPS == {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520,
                         "libero_90": 400}
    assert max_steps_for("libero_goal_swap") == 300 and max_steps_for("libero_10_lan") == 520
    assert max_steps_for("libero_spatial", override=7) == 7


def test_noop_steps_step_limit_and_initial_states(shared_env, spatial_task, tmp_path) -> None:
    policy = Recorder([OPEN], unnorm_keys=["bridge_orig", "libero_spatial_no_noops"])
    protocol = resolve_protocol(policy, "libero_spatial", max_steps=3)
    assert protocol.unnorm_key == "libero_spatial_no_noops"  # the release's fallback
    sent: list[list[list[float]]] = []
    summary = evaluate_suite(policy, protocol, tmp_path, tasks=[0], trials=2, progress=False,
                             env_factory=lambda task: shared_env,
                             on_episode=lambda record, result: sent.append(list(shared_env.actions)))
    assert len(sent) == 2
    for actions in sent:
        assert len(actions) == 10 + 3  # 10 no-ops, then max_steps policy steps
        assert actions[:10] == [list(NOOP_ACTION)] * 10
        assert actions[10:] == [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]] * 3  # open (1) -> -1 for the robot
    for i, state in enumerate(shared_env.init_states):
        np.testing.assert_array_equal(state, spatial_task.init_states[i])  # episode i, initial state i
    assert len(policy.calls) == 6
    first = policy.calls[0]
    assert first["image"].shape == (224, 224, 3) and first["image"].dtype == np.uint8
    assert first["instruction"] == spatial_task.instruction and first["wrist"] is None and first["proprio"] is None
    assert summary["total"]["episodes"] == 2 and summary["total"]["successes"] == 0
    rows = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [(r["task"], r["init_state"], r["steps"], r["success"]) for r in rows] == [(0, 0, 3, False),
                                                                                        (0, 1, 3, False)]
    assert all(r["seconds"] > 0 for r in rows)


def test_success_is_done_and_stops_the_episode(shared_env, spatial_task) -> None:
    shared_env.done_at = 2
    policy = Recorder([OPEN], wrist=True, proprio=True)
    protocol = resolve_protocol(policy, "libero_spatial", unnorm_key="libero_spatial", max_steps=50)
    result = run_episode(shared_env, spatial_task, 4, policy, protocol)
    assert result.success and result.steps == 2 and result.queries == 2
    call = policy.calls[0]
    assert call["wrist"].shape == (224, 224, 3) and call["proprio"].shape == (8,)
    assert call["unnorm_key"] == "libero_spatial"


def test_chunks_execute_execute_steps_actions_per_query(shared_env, spatial_task) -> None:
    chunk = np.zeros((4, 7))
    chunk[:, 0] = [0.1, 0.2, 0.3, 0.4]  # which action of the chunk ran is visible in x
    chunk[:, 6] = [1.0, 0.0, 1.0, 0.0]
    policy = Recorder([chunk], chunk=4)
    protocol = resolve_protocol(policy, "libero_spatial", execute_steps=2, max_steps=5)
    result = run_episode(shared_env, spatial_task, 0, policy, protocol)
    assert result.queries == 3 and result.steps == 5
    executed = np.array(shared_env.actions[10:])
    np.testing.assert_allclose(executed[:, 0], [0.1, 0.2, 0.1, 0.2, 0.1])  # the first 2 of each chunk
    np.testing.assert_array_equal(executed[:, 6], [-1.0, 1.0, -1.0, 1.0, -1.0])
    whole = resolve_protocol(Recorder([chunk], chunk=4), "libero_spatial", max_steps=5)
    assert whole.execute_steps is None  # default: the whole chunk (OFT)


def test_a_killed_evaluation_resumes_without_counting_twice(shared_env, tmp_path) -> None:
    def run(policy: Any) -> dict:
        protocol = resolve_protocol(policy, "libero_spatial", unnorm_key="k", max_steps=2)
        return evaluate_suite(policy, protocol, tmp_path, tasks="0", trials=3, progress=False,
                              env_factory=lambda task: shared_env)

    killed = Recorder([OPEN], unnorm_keys=["k"], stop_at_query=3)  # dies in episode 1's second step
    with pytest.raises(KeyboardInterrupt):
        run(killed)
    log = tmp_path / "episodes.jsonl"
    assert [json.loads(line)["init_state"] for line in log.read_text().splitlines()] == [0]
    with open(log, "a") as f:
        f.write('{"task": 0, "init_st')  # a line cut short by the kill
    resumed = Recorder([OPEN], unnorm_keys=["k"])
    summary = run(resumed)
    assert len(resumed.calls) == 2 * 2  # episodes 1 and 2 only
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert sorted((r["task"], r["init_state"]) for r in rows) == [(0, 0), (0, 1), (0, 2)]
    assert summary["total"]["episodes"] == 3
    again = Recorder([OPEN], unnorm_keys=["k"])
    assert run(again)["total"]["episodes"] == 3 and not again.calls  # nothing left to run
    with pytest.raises(ValueError, match="other settings.*max_steps: was 2, now 9"):
        evaluate_suite(again, resolve_protocol(again, "libero_spatial", unnorm_key="k", max_steps=9), tmp_path,
                       tasks="0", trials=3, progress=False, env_factory=lambda task: shared_env)


def test_the_project_s_in_process_policy_through_the_adapter(tiny_vla, fake_env, spatial_task) -> None:
    from prismatic.eval.libero.policy import EvalPolicyAdapter
    from prismatic.eval.policies import InProcessPolicy

    model, processor = tiny_vla
    adapter = EvalPolicyAdapter(InProcessPolicy(model, processor))
    protocol = resolve_protocol(adapter, "libero_spatial", max_steps=3)
    assert adapter.unnorm_keys == ["tiny_ds"] and protocol.unnorm_key == "tiny_ds"  # a model's only key
    assert (adapter.action_chunk, adapter.crops_images, adapter.needs_wrist) == (1, False, False)
    result = run_episode(fake_env, spatial_task, 0, adapter, protocol)
    assert (result.queries, result.steps, result.error) == (3, 3, None)


def test_an_oft_style_model_gets_wrist_state_and_open_loop_chunks(shared_env, spatial_task) -> None:
    """A tiny l1-head model with 4-step chunks, the wrist camera and the 8-D state, in-process: the harness sends
    both frames and the state, and executes whole chunks (OFT's default) open-loop."""
    import torch

    from prismatic.conf.models import ModelConfig
    from prismatic.eval.libero.policy import EvalPolicyAdapter
    from prismatic.eval.policies import InProcessPolicy
    from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
    from tiny_models import TINY_MODEL, tiny_norm_stats

    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, tiny_norm_stats(7, key="libero_spatial_no_noops"), tokenizer, action_head="l1",
                        action_chunk=4, action_dim=7, num_images_in_input=2, proprio_dim=8)
    torch.manual_seed(0)
    adapter = EvalPolicyAdapter(InProcessPolicy(build_vla(config).eval(), build_processor(config, tokenizer)))
    protocol = resolve_protocol(adapter, "libero_spatial", max_steps=6)
    assert (protocol.wrist, protocol.proprio, protocol.unnorm_key) == (True, True, "libero_spatial_no_noops")
    result = run_episode(shared_env, spatial_task, 0, adapter, protocol)
    assert (result.steps, result.queries, result.error) == (6, 2, None)  # 4 + 2 actions from 2 chunks


class FakeRun:
    """What the harness needs of a wandb run: ``log``."""

    def __init__(self) -> None:
        self.logged: list[dict] = []

    def log(self, metrics: dict) -> None:
        self.logged.append(metrics)


def test_wandb_gets_the_success_rates(fake_env, tmp_path, spatial_task) -> None:
    policy, run = Recorder([OPEN], unnorm_keys=["k"]), FakeRun()
    protocol = resolve_protocol(policy, "libero_spatial", max_steps=1)
    evaluate_suite(policy, protocol, tmp_path, tasks="0", trials=2, progress=False, wandb_run=run,
                   env_factory=lambda task: fake_env)
    assert run.logged == [{f"success_rate/{spatial_task.instruction}": 0.0, "success_rate/total": 0.0,
                           "num_episodes/total": 2}]


def test_init_states_pick_a_split_and_the_camera_size_reaches_the_environment(fake_env, tmp_path, monkeypatch,
                                                                               spatial_task) -> None:
    """``init_states`` runs exactly those stored states (a test split 10-19 beside a validation split 0-9) and the
    summary counts only them; the default environments are built at the protocol's camera size."""
    import prismatic.eval.libero.evaluate as evaluate_module

    built: list[int] = []
    started: list[int] = []

    class Tracking(type(fake_env)):
        def set_init_state(self, state):
            started.append(next(i for i, s in enumerate(spatial_task.init_states) if np.array_equal(s, state)))
            return super().set_init_state(state)

    def make_env(task, camera_size):
        built.append(camera_size)
        return Tracking()

    monkeypatch.setattr(evaluate_module, "make_env", make_env)
    policy = Recorder([OPEN], unnorm_keys=["k"])
    protocol = resolve_protocol(policy, "libero_spatial", max_steps=1, camera_size=128)
    assert protocol.camera_size == 128 and protocol.to_dict()["camera_size"] == 128
    summary = evaluate_suite(policy, protocol, tmp_path, tasks="0", init_states=range(10, 13), progress=False)
    assert built == [128] and started == [10, 11, 12]
    assert summary["total"]["episodes"] == 3
    summary = evaluate_suite(policy, protocol, tmp_path, tasks="0", init_states=[0, 10], progress=False)
    assert started == [10, 11, 12, 0] and summary["total"]["episodes"] == 2  # 10 was already recorded
    with pytest.raises(ValueError, match="has 50 initial states; init_states must be below that, got 50"):
        evaluate_suite(policy, protocol, tmp_path, tasks="0", init_states=[50], progress=False)


def test_the_camera_size_defaults_to_the_size_the_policy_s_frames_were_recorded_at() -> None:
    """A checkpoint trained on 128 px renders (its settings' ``cameras[0].recorded``) is evaluated at 128 px with
    no flag; an explicit size wins; settings without the size (a released checkpoint, a non-square or unknown size)
    give the release's 256."""
    from types import SimpleNamespace

    from prismatic.vla.policy_settings import CameraSettings, PolicySettings

    def with_settings(*cameras: CameraSettings) -> Recorder:
        policy = Recorder([OPEN], unnorm_keys=["k"])
        policy.settings = PolicySettings(cameras=cameras)
        return policy

    recorded = with_settings(CameraSettings("primary", (112, 112), (128, 128)), CameraSettings("wrist", (112, 112)))
    assert resolve_protocol(recorded, "libero_object").camera_size == 128
    assert resolve_protocol(recorded, "libero_object", camera_size=256).camera_size == 256
    served = Recorder([OPEN], unnorm_keys=["k"])  # a server's /metadata: the settings as JSON
    served.settings = {"cameras": [{"name": "primary", "resize": [224, 224], "recorded": [128, 128]}]}
    assert resolve_protocol(served, "libero_object").camera_size == 128
    for policy in (with_settings(CameraSettings("primary", (112, 112))),
                   with_settings(CameraSettings("primary", (112, 112), (128, 160))),
                   Recorder([OPEN], unnorm_keys=["k"]), SimpleNamespace(unnorm_keys=["k"], settings=None)):
        assert resolve_protocol(policy, "libero_object").camera_size == 256


def test_an_evaluation_from_before_camera_size_resumes_at_the_release_s_256(fake_env, tmp_path) -> None:
    policy = Recorder([OPEN], unnorm_keys=["k"])
    protocol = resolve_protocol(policy, "libero_spatial", max_steps=1)
    evaluate_suite(policy, protocol, tmp_path, tasks="0", trials=1, progress=False, env_factory=lambda t: fake_env)
    saved = json.loads((tmp_path / "protocol.json").read_text())
    del saved["camera_size"]  # as an older version wrote it
    (tmp_path / "protocol.json").write_text(json.dumps(saved))
    summary = evaluate_suite(policy, protocol, tmp_path, tasks="0", trials=2, progress=False,
                             env_factory=lambda t: fake_env)
    assert summary["total"]["episodes"] == 2
    with pytest.raises(ValueError, match="camera_size: was 256, now 128"):
        evaluate_suite(policy, resolve_protocol(policy, "libero_spatial", max_steps=1, camera_size=128), tmp_path,
                       tasks="0", trials=2, progress=False, env_factory=lambda t: fake_env)


class CountingRobosuite:
    """What the camera gate touches of robosuite's environment: ``_observables`` (image observables and a state
    one) whose sensors are called once a step, and ``modify_observable``; each camera frame is filled with the
    number of the step it was rendered at, and every render is counted."""

    class Observable:
        def __init__(self, name: str, modality: str, sensor: Any) -> None:
            self.name, self.modality, self._sensor = name, modality, sensor

    def __init__(self) -> None:
        self.t, self.rendered = 0, []
        self.build()

    def build(self) -> None:  # as LIBERO's hard reset: new observables, new sensors
        def camera(name: str) -> Any:
            def render(obs_cache: dict) -> np.ndarray:
                self.rendered.append((name, self.t))
                return np.full((256, 256, 3), self.t, dtype=np.uint8)

            render.__modality__ = "image"
            return render

        state = lambda obs_cache: np.array([0.1, -0.2, 1.0])  # noqa: E731
        state.__modality__ = "robot0_proprio"
        self._observables = {"agentview_image": self.Observable("agentview_image", "image", camera("agentview")),
                             "robot0_eye_in_hand_image": self.Observable("robot0_eye_in_hand_image", "image",
                                                                         camera("wrist")),
                             "robot0_eef_pos": self.Observable("robot0_eef_pos", "robot0_proprio", state)}

    def modify_observable(self, name: str, attribute: str, modifier: Any) -> None:
        assert attribute == "sensor"
        self._observables[name]._sensor = modifier

    def observe(self) -> dict:
        return {name: o._sensor({}) for name, o in self._observables.items()}


class GatedFakeEnv:
    """LIBERO's wrapper around :class:`CountingRobosuite`: ``reset`` rebuilds, ``step`` advances one step."""

    def __init__(self) -> None:
        self.env = CountingRobosuite()

    def reset(self) -> dict:
        self.env.t = 0
        self.env.build()
        return self.env.observe()

    def set_init_state(self, state: np.ndarray) -> dict:
        return self.env.observe()

    def step(self, action: list[float]) -> tuple:
        self.env.t += 1
        return self.env.observe(), 0.0, False, {}

    def close(self) -> None:
        pass


def test_the_cameras_render_only_the_frames_the_policy_reads(spatial_task) -> None:
    """4 actions per query over 12 policy steps: queries at steps 10, 14 and 18 read the frames rendered at steps
    10, 14 and 18 (returned by the step before, as always); with the gate those are the only renders after the
    initial state's, and the policy gets the same frames as when every step renders."""
    chunk = np.tile(OPEN, (8, 1))
    got = {}
    for every_step in (True, False):
        env, policy = GatedFakeEnv(), Recorder([chunk], unnorm_keys=["k"], wrist=True, chunk=8)
        protocol = resolve_protocol(policy, "libero_spatial", max_steps=12, execute_steps=4)
        result = run_episode(env, spatial_task, 0, policy, protocol, render_unread_frames=every_step)
        assert (result.steps, result.queries) == (12, 3)
        got[every_step] = ([c["image"] for c in policy.calls], [c["wrist"] for c in policy.calls], env.env.rendered)
    for images in (got[True][0], got[False][0], got[True][1], got[False][1]):
        assert [int(np.median(i)) for i in images] == [10, 14, 18]  # the step each frame was rendered at
    for a, b in zip(got[True][0] + got[True][1], got[False][0] + got[False][1]):
        np.testing.assert_array_equal(a, b)
    assert {t for _, t in got[True][2]} == set(range(23))  # reset, initial state, 22 steps: every one renders
    assert sorted({t for _, t in got[False][2]}) == [0, 10, 14, 18]  # the reset's and initial state's, then reads
    assert len(got[False][2]) == 2 * 5 and len(got[True][2]) == 2 * 24


@pytest.mark.slow
def test_skipping_unread_frames_leaves_the_real_episode_bit_for_bit(spatial_task) -> None:
    """On the simulator, with a policy whose actions follow its frames: the same frames, states and actions
    whether the cameras render every step or only before queries (each run in a fresh environment, seeded as the
    harness seeds it: an episode's objects also depend on the environment's random state)."""
    from prismatic.eval.libero.suites import make_env


    class FrameDriven(Recorder):
        def act(self, image, instruction, **kwargs):
            super().act(image, instruction, **kwargs)
            level = float(image.astype(np.float64).mean()) / 255.0  # the next actions depend on the pixels
            return np.array([[0.3 * np.sin(7 * level + k), 0.2 * np.cos(5 * level + k), 0.1, 0, 0, 0, -1.0]
                             for k in range(8)])

    class Recording:  # the actions sent; the gate finds robosuite's environment through ``env``
        def __init__(self, env):
            self.env, self.actions = env, []

        def reset(self):
            return self.env.reset()

        def set_init_state(self, state):
            return self.env.set_init_state(state)

        def step(self, action):
            self.actions.append(list(action))
            return self.env.step(action)

    runs = []
    for every_step in (True, False):
        real_env = make_env(spatial_task)
        env, policy = Recording(real_env), FrameDriven([OPEN], unnorm_keys=["k"], wrist=True, proprio=True, chunk=8)
        protocol = resolve_protocol(policy, "libero_spatial", max_steps=24, execute_steps=4)
        try:
            result = run_episode(env, spatial_task, 0, policy, protocol, render_unread_frames=every_step)
        finally:
            real_env.close()
        runs.append((result.steps, policy.calls, env.actions))
    (steps_a, calls_a, actions_a), (steps_b, calls_b, actions_b) = runs
    assert steps_a == steps_b == 24 and len(calls_a) == len(calls_b) == 6
    for a, b in zip(calls_a, calls_b):
        for key in ("image", "wrist", "proprio"):
            np.testing.assert_array_equal(a[key], b[key])
    assert actions_a == actions_b


class CarryingEnv:
    """FakeEnv with two objects and a basket (and a relative position, as LIBERO has): ``bowl`` drops 1 cm while the no-op steps settle it, then moves 1 cm a
    policy step; ``plate`` slides 1 mm a step; nothing else moves."""

    def __init__(self, fake_env: Any) -> None:
        self.fake, self.t = fake_env, 0

    def _obs(self) -> dict:
        settled = min(self.t, 10)
        moving = max(self.t - 10, 0)
        return {**self.fake.obs, "bowl_1_pos": np.array([0.01 * moving, 0.0, 0.9 - 0.001 * settled]),
                "plate_1_pos": np.array([0.0, 0.001 * self.t, 0.9]), "basket_1_pos": np.array([0.3, 0.3, 0.9]),
                "bowl_1_to_robot0_eef_pos": np.array([0.5 * self.t, 0.0, 0.0])}  # relative: not an object

    def reset(self) -> dict:
        self.t = 0
        return self._obs()

    def set_init_state(self, state: np.ndarray) -> dict:
        return self._obs()

    def step(self, action: list[float]) -> tuple:
        self.t += 1
        return self._obs(), 0.0, False, {}

    def close(self) -> None:
        pass


def test_each_episode_records_the_objects_it_moved_and_the_summary_counts_them_per_miss(fake_env, spatial_task,
                                                                                       tmp_path) -> None:
    """``moved``: displacement from the first policy step (after the objects settled) to the end, largest first,
    the robot's own positions left out; the summary names the object each miss moved most, ``nothing`` below 2 cm."""
    from prismatic.eval.libero.results import format_summary, moved_most, summarize
    from prismatic.eval.libero.rollout import moved_objects, object_positions

    env = CarryingEnv(fake_env)
    policy = Recorder([OPEN])
    protocol = resolve_protocol(policy, "libero_spatial", unnorm_key="k", max_steps=5)
    result = run_episode(env, spatial_task, 0, policy, protocol)
    assert result.moved == {"bowl_1": 0.05, "plate_1": 0.005, "basket_1": 0.0}  # the settling drop is not counted
    assert "robot0_eef" not in object_positions(env._obs()) and set(object_positions(env._obs())) == {
        "bowl_1", "plate_1", "basket_1"}
    assert moved_objects({"a": np.zeros(3)}, {"a": np.ones(3)}, k=1) == {"a": round(3 ** 0.5, 3)}
    summary = evaluate_suite(policy, protocol, tmp_path, tasks=[0], trials=1, progress=False,
                             env_factory=lambda task: CarryingEnv(fake_env))
    record = json.loads((tmp_path / "episodes.jsonl").read_text())
    assert record["moved"] == {"bowl_1": 0.05, "plate_1": 0.005, "basket_1": 0.0}
    assert summary["tasks"]["0"]["misses_moved_most"] == {"bowl_1": 1}
    assert format_summary(summary, "libero_spatial").splitlines()[1].endswith("  bowl_1 x1")
    still = {"task": 0, "init_state": 1, "success": False, "steps": 5, "seconds": 1.0, "moved": {"plate_1": 0.01}}
    won = {**still, "init_state": 2, "success": True, "moved": {"bowl_1": 0.4}}
    assert moved_most(still) == "nothing" and moved_most(won) == "bowl_1" and moved_most({}) == "nothing"
    assert summarize([record, still, won])["tasks"]["0"]["misses_moved_most"] == {"bowl_1": 1, "nothing": 1}
    assert "misses_moved_most" not in summarize([won])["tasks"]["0"]  # no miss, nothing to say


@pytest.mark.slow
def test_a_still_robot_moves_no_object_in_the_real_simulator(real_env, spatial_task) -> None:
    """On the simulator the record names the scene's objects, and a policy that holds the arm still (the gripper
    open) leaves every one of them within 2 cm of where it settled."""
    from prismatic.eval.libero.results import moved_most

    protocol = resolve_protocol(Recorder([OPEN]), "libero_spatial", unnorm_key="k", max_steps=5)
    result = run_episode(real_env, spatial_task, 0, Recorder([OPEN]), protocol)
    assert len(result.moved) == 3 and {"akita_black_bowl_1", "akita_black_bowl_2"} <= set(result.moved)
    assert moved_most({"moved": result.moved}) == "nothing"
