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
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from prismatic.eval.libero.policy import NOOP_ACTION, EvalProtocol, LiberoPolicy
from prismatic.eval.libero.preprocess import PRIMARY_CAMERA, WRIST_CAMERA, postprocess_action, prepare_frame, robot_state
from prismatic.eval.libero.suites import LiberoTask
from prismatic.serving.client import ChunkBuffer

ACTION_DIM = 7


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


def _check_action(action: Any) -> np.ndarray:
    chunk = np.asarray(action, dtype=np.float64)
    chunk = chunk[None] if chunk.ndim == 1 else chunk
    if chunk.ndim != 2 or chunk.shape[1] != ACTION_DIM or not len(chunk) or not np.all(np.isfinite(chunk)):
        raise ValueError(f"the policy must return finite actions of shape ({ACTION_DIM},) or (K, {ACTION_DIM}); "
                         f"got shape {np.shape(action)}")
    return chunk


def run_episode(env: Any, task: LiberoTask, init_state: int, policy: LiberoPolicy, protocol: EvalProtocol,
                record_video: bool = False) -> EpisodeResult:
    """Run episode ``init_state`` of ``task`` in ``env`` (built by :func:`~prismatic.eval.libero.suites.make_env`)."""
    if not 0 <= init_state < task.n_init_states:
        raise ValueError(f"task {task.index} of {task.suite} has initial states 0..{task.n_init_states - 1}, "
                         f"got {init_state}")
    start = time.perf_counter()
    sim = prep = pol = 0.0
    env.reset()
    obs = env.set_init_state(task.init_states[init_state])
    buffer = ChunkBuffer(protocol.execute_steps)
    frames: list[np.ndarray] = []
    t = steps = queries = 0
    success, error = False, None
    while t < protocol.max_steps + protocol.num_steps_wait:
        if t < protocol.num_steps_wait:
            action = list(NOOP_ACTION)
        else:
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
    return EpisodeResult(success, steps, queries, time.perf_counter() - start, sim, prep, pol, error, frames)
