"""One LIBERO episode, step for step as the OpenVLA release runs it, with OpenVLA-OFT's extra inputs and chunks.

The release's episode: reset the task's environment, load initial state ``i`` for episode ``i``, send the no-op
action ``[0, 0, 0, 0, 0, 0, -1]`` for 10 steps while the objects settle (their observations are not shown to the
policy), then up to ``max_steps`` policy steps; the episode succeeds when the environment reports ``done``. Each
policy step prepares the frame (:func:`~prismatic.eval.libero.preprocess.prepare_frame`), queries the policy and
post-processes the gripper.

Where the two reference evaluations differ, each model family gets its own:

- Inputs: the release's models see the third-person camera only; a model that takes them (OFT's) also gets the
  wrist camera (``robot0_eye_in_hand_image``, rotated and resized the same way) and the 8-D state.
- Chunks: the release's models return one action per query; a chunked model's first ``execute_steps`` actions
  are executed open-loop before the next query (OFT's ``num_open_loop_steps``, default the whole chunk). OFT
  fills a ``deque(maxlen=num_open_loop_steps)`` with the whole chunk, which keeps its *last* actions when fewer
  are executed than predicted; here the *first* ones are executed, the ones the model predicted for these steps.
- Errors: both references count an episode whose simulator raised as a failure; here a simulator error does the
  same and is recorded with the episode, while a policy error (a server gone away) stops the evaluation instead
  of scoring zeros.

Why an episode failed: each episode records the objects that moved most between the first policy step and the
end (``moved``, metres, from the simulator's ``<object>_pos`` observations, which the policy never sees), so a
miss reads as the wrong object carried, the right one dropped, or nothing grasped.

Speed: the cameras are rendered only on the steps whose frames are read (the last no-op step's and each step
before a query; every step when recording video). On a CPU the two frames are most of a step (about 85 of 95 ms
at 128 px), and a policy executing 4 actions per query reads one step's frames in four. Rendering reads the
simulation and never changes it, and each frame that is read is rendered at the moment it would have been, so the
policy's inputs, actions and episodes are bit for bit those of rendering every step (a slow test checks it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

import numpy as np

from prismatic.eval.libero.policy import NOOP_ACTION, EvalProtocol, LiberoPolicy
from prismatic.eval.libero.preprocess import PRIMARY_CAMERA, WRIST_CAMERA, postprocess_action, prepare_frame, robot_state
from prismatic.eval.libero.suites import LiberoTask
from prismatic.serving.client import ChunkBuffer

ACTION_DIM = 7
#: objects listed in an episode's ``moved`` record (the largest displacements)
MOVED_OBJECTS = 3


def object_positions(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Every object's position in a LIBERO observation (``<object>_pos`` keys; the robot's own and the relative
    ``<object>_to_robot0_eef_pos`` are left out)."""
    return {key[:-len("_pos")]: np.asarray(value, dtype=np.float64) for key, value in obs.items()
            if key.endswith("_pos") and not key.startswith("robot") and "_to_" not in key
            and np.shape(value) == (3,)}


def moved_objects(start: Mapping[str, np.ndarray], end: Mapping[str, np.ndarray],
                  k: int = MOVED_OBJECTS) -> dict[str, float]:
    """The ``k`` objects that moved most from ``start`` to ``end`` (name -> metres, to the millimetre), largest
    first."""
    moved = {name: float(np.linalg.norm(end[name] - pos)) for name, pos in start.items() if name in end}
    return {name: round(d, 3) for name, d in sorted(moved.items(), key=lambda kv: -kv[1])[:k]}


@dataclass
class EpisodeResult:
    """What one episode gave: success, policy steps executed, queries, and where its time went (seconds)."""

    success: bool
    steps: int
    queries: int
    seconds: float
    sim_seconds: float = 0.0
    prepare_seconds: float = 0.0
    policy_seconds: float = 0.0
    error: Optional[str] = None
    frames: list[np.ndarray] = field(default_factory=list)
    #: the objects that moved most from the first policy step to the end (:func:`moved_objects`)
    moved: dict[str, float] = field(default_factory=dict)


def _check_action(action: Any) -> np.ndarray:
    chunk = np.asarray(action, dtype=np.float64)
    chunk = chunk[None] if chunk.ndim == 1 else chunk
    if chunk.ndim != 2 or chunk.shape[1] != ACTION_DIM or not len(chunk) or not np.all(np.isfinite(chunk)):
        raise ValueError(f"the policy must return finite actions of shape ({ACTION_DIM},) or (K, {ACTION_DIM}); "
                         f"got shape {np.shape(action)}")
    return chunk


class CameraGate:
    """Renders the camera observations of a LIBERO environment only while :attr:`render` is true; otherwise each
    camera's observation keeps its last frame (never read). LIBERO's hard reset rebuilds the observations, so
    :meth:`install` goes after every ``reset()``. An environment without robosuite's observables (a stand-in in
    the tests, a remote simulator) is left as it is."""

    def __init__(self, env: Any) -> None:
        self.render = True
        self._env = env
        self._last: dict[str, Any] = {}

    @staticmethod
    def _robosuite_env(env: Any) -> Any:
        for _ in range(4):  # LIBERO's wrapper -> robosuite's environment (and the tests' wrappers around them)
            if hasattr(env, "_observables") and hasattr(env, "modify_observable"):
                return env
            env = getattr(env, "env", None)
        return None

    def install(self) -> None:
        inner = self._robosuite_env(self._env)
        if inner is None:
            return
        self.render, self._last = True, {}  # a new episode: nothing of the last one's frames is kept
        for name, observable in inner._observables.items():
            if observable.modality == "image":
                inner.modify_observable(name, "sensor", self._gated(name, observable._sensor))

    def _gated(self, name: str, sensor: Any) -> Any:
        def gated(obs_cache: dict[str, Any]) -> Any:
            if self.render or name not in self._last:
                self._last[name] = sensor(obs_cache)
            return self._last[name]

        gated.__modality__ = sensor.__modality__  # robosuite's @sensor marker, which the observable reads
        return gated


def run_episode(env: Any, task: LiberoTask, init_state: int, policy: LiberoPolicy, protocol: EvalProtocol,
                record_video: bool = False, render_unread_frames: bool = False) -> EpisodeResult:
    """Run episode ``init_state`` of ``task`` in ``env`` (built by :func:`~prismatic.eval.libero.suites.make_env`);
    ``render_unread_frames``: render the cameras on every step, as the release does (same episode, slower)."""
    if not 0 <= init_state < task.n_init_states:
        raise ValueError(f"task {task.index} of {task.suite} has initial states 0..{task.n_init_states - 1}, "
                         f"got {init_state}")
    start = time.perf_counter()
    sim = prep = pol = 0.0
    env.reset()
    gate = CameraGate(env)
    if not (record_video or render_unread_frames):
        gate.install()
    obs = env.set_init_state(task.init_states[init_state])
    buffer = ChunkBuffer(protocol.execute_steps)
    frames: list[np.ndarray] = []
    t = steps = queries = 0
    success, error = False, None
    start_positions: Optional[dict[str, np.ndarray]] = None
    while t < protocol.max_steps + protocol.num_steps_wait:
        if t < protocol.num_steps_wait:
            action = list(NOOP_ACTION)
        else:
            if start_positions is None:  # the objects as they settled, when the policy first sees them
                start_positions = object_positions(obs)
            if record_video:
                frames.append(np.ascontiguousarray(obs[PRIMARY_CAMERA][::-1, ::-1]))
            if buffer.needs_query:
                t0 = time.perf_counter()
                image = prepare_frame(obs[PRIMARY_CAMERA], protocol.image_size, protocol.harness_crops,
                                      protocol.crop_area)
                wrist = (prepare_frame(obs[WRIST_CAMERA], protocol.image_size, protocol.harness_crops,
                                       protocol.crop_area) if protocol.wrist else None)
                state = robot_state(obs) if protocol.proprio else None
                t1 = time.perf_counter()
                answer = policy.act(image, task.instruction, unnorm_key=protocol.unnorm_key, wrist_image=wrist,
                                    proprio=state)
                t2 = time.perf_counter()
                prep, pol = prep + t1 - t0, pol + t2 - t1
                buffer.push(_check_action(answer))
                queries += 1
            action = postprocess_action(buffer.pop(), protocol.gripper).tolist()
        # the frames this step returns are read only by a next query (the first after the last no-op step)
        last = t + 1 == protocol.max_steps + protocol.num_steps_wait
        gate.render = not last and (t + 1 == protocol.num_steps_wait
                                    or (t >= protocol.num_steps_wait and buffer.needs_query))
        t0 = time.perf_counter()
        try:
            obs, _, done, _ = env.step(action)
        except Exception as exc:  # noqa: BLE001 - the references count a crashed episode as failed
            error = f"{type(exc).__name__}: {exc}"
            break
        finally:
            sim += time.perf_counter() - t0
        if t >= protocol.num_steps_wait:
            steps += 1
            if done:
                success = True
                break
        t += 1
    moved = moved_objects(start_positions, object_positions(obs)) if start_positions is not None else {}
    return EpisodeResult(success, steps, queries, time.perf_counter() - start, sim, prep, pol, error, frames, moved)
