"""Meta-World MT1 tasks as headless, fast-rendering, language-labelled environments with split goal sets.

Rendering. Meta-World scenes ship with 4096-px shadow maps and 4x multisampling, which dominate the cost of a small
offscreen frame on a CPU (Mesa llvmpipe). Before the first render this wrapper sets ``model.vis.quality.shadowsize
= 0`` and ``offsamples = 0`` and turns the scene's shadow and reflection flags off; the frames look the same at
128 px. Measured on a 2-core machine without a GPU (Mesa llvmpipe; ``push-v3``, 128x128, mean of 50 frames):
CPU time of the process per frame (all threads), and wall time in parentheses, which is inflated here because
other jobs kept the load at about 5 during the measurement:

    ======  =======  ================  ==============
    camera  backend  as shipped (ms)   fast (ms)
    ======  =======  ================  ==============
    corner  EGL      256 (896)         20 (57)
    close   EGL      238 (684)         16 (30)
    corner  OSMesa   250 (432)         19 (28)
    close   OSMesa   227 (415)         16 (26)
    ======  =======  ================  ==============

A whole env step with rendering costs about 20 CPU-ms (physics about 3 ms).

The headless OpenGL backend is picked by :func:`ensure_headless_gl` (``MUJOCO_GL=egl``, else ``osmesa``; a value
the user set is kept). Every render first makes the env's own GL context current, because gymnasium's renderer
only does that when one env holds several viewers: with several envs in one process (the evaluation harness steps
several in lockstep), frames would otherwise be drawn into another env's context and come out black or wrong.

Camera. The default ``"close"`` view is a free camera aimed at the workspace from the front-right of the robot
(the side of Meta-World's ``corner4`` camera, with MuJoCo's default 45-degree field of view instead of its 60): the
gripper, the object and the goal marker of every task stay in view over whole expert episodes (seen from the
``corner`` side, the arm hides the gripper in a close view), and they are larger than in ``corner`` / ``corner4``,
whose frames are half background. Any camera of the Meta-World model (``corner``, ``corner2``,
``corner3``, ``corner4``, ``topview``, ``behindGripper``, ``gripperPOV``) also works; the ``corner*`` cameras
are mounted upside down (their image up axis points to the floor) and their frames are rotated by 180 degrees.

Wrist camera. With ``wrist=True`` observations also hold ``image_wrist``, the same-size frame of Meta-World's
``gripperPOV`` camera (:data:`WRIST_CAMERA`), drawn by the same viewer in the same GL context; it is rendered only
when asked for, because a frame costs as much as the primary one (about 20 CPU-ms). The model has two cameras that
move with the hand, and ``gripperPOV`` is the one that works as a wrist camera: it sits on the hand, looks down
past the fingers (visible at the bottom-left of every frame) at what lies under and ahead of the gripper, and the
window handle, the button and the drawer handle come into view as the hand approaches them. ``behindGripper``
is a chase camera half a metre behind the hand, looking forward: at the start of window-open and
button-press-topdown episodes the robot's own arm fills its whole frame, and later it shows the gripper small and
from behind, much like the primary view. Both are upright as rendered (no rotation).

Goals. ``gymnasium.make("Meta-World/MT1", seed=s, num_goals=n)`` draws ``n`` random task instances ("goals":
object and target positions) from ``s``. Training goals come from MT1 seed ``2 * seed`` and held-out evaluation
goals from ``2 * seed + 1`` (:func:`mt1_seed`), so no evaluation seed is ever a training seed, for any pair of
user seeds; the positions are continuous draws, so the two goal sets share no goal (the tests check it). Episode
``i`` of an env uses goal ``i mod n`` (no sampling with replacement, no repeats within ``n`` episodes).

Actions. The env takes Meta-World's 4-D action in [-1, 1]: end-effector xyz delta and gripper effort with +1 =
close. Policies and the dataset use the OpenVLA convention (gripper 1 = open, 0 = closed);
:func:`to_env_action` / :func:`from_env_action` convert.
"""

from __future__ import annotations

import os
import pickle
from typing import Any, Literal

try:
    import gymnasium
except ImportError as exc:  # the core install is the training library
    raise ImportError(f"the Meta-World evaluation needs the simulator ({exc.name} is missing): "
                      f"pip install -e '.[sim]'") from exc
import numpy as np

from prismatic.eval.headless_gl import select_gl_backend

Split = Literal["train", "eval"]

#: Natural-language instruction of each supported task (the MT10 tasks plus a few more).
TASK_INSTRUCTIONS: dict[str, str] = {
    "reach-v3": "reach the goal",
    "push-v3": "push the puck to the goal",
    "pick-place-v3": "pick up the puck and place it at the goal",
    "button-press-topdown-v3": "press the button from the top",
    "button-press-v3": "press the button from the front",
    "drawer-open-v3": "open the drawer",
    "drawer-close-v3": "close the drawer",
    "door-open-v3": "open the door",
    "door-close-v3": "close the door",
    "window-open-v3": "slide the window open",
    "window-close-v3": "slide the window closed",
    "peg-insert-side-v3": "insert the peg into the hole from the side",
    "faucet-open-v3": "turn the faucet handle to open it",
    "faucet-close-v3": "turn the faucet handle to close it",
    "coffee-button-v3": "press the button on the coffee machine",
    "plate-slide-v3": "slide the plate into the goal",
}

#: Step limit of an episode per task: about 1.5x the scripted expert's longest successful episode on 20 held-out
#: goals (reach 65, push 73, pick-place 61, button-press-topdown 75, drawer-open 92, door-open 90 steps; door-open
#: took 119 on a goal of another seed; window-open 90 on 6 goals). Failed episodes run to the limit, so it bounds the cost of evaluating a
#: weak policy.
DEFAULT_MAX_STEPS: dict[str, int] = {
    "reach-v3": 100,
    "push-v3": 110,
    "pick-place-v3": 100,
    "button-press-topdown-v3": 115,
    "drawer-open-v3": 140,
    "door-open-v3": 140,
    "window-open-v3": 135,
}
FALLBACK_MAX_STEPS = 150
MAX_PATH_LENGTH = 500  # Meta-World refuses to step an episode past this

#: Free-camera pose of the ``"close"`` view (MuJoCo ``mjvCamera`` fields; metres and degrees).
CLOSE_CAMERA: dict[str, Any] = {"lookat": (-0.03, 0.70, 0.20), "distance": 1.3, "azimuth": 140.0, "elevation": -35.0}
DEFAULT_CAMERA = "close"
#: The hand-mounted camera of the Meta-World model used as the wrist view (see the module docstring for why).
WRIST_CAMERA = "gripperPOV"

_RENDER_HELP = (
    "Meta-World renders offscreen through EGL or OSMesa and neither works here. Install one of the Debian "
    "packages: `apt-get install -y libegl1` (EGL; it pulls in Mesa's libegl-mesa0) or "
    "`apt-get install -y libosmesa6` (OSMesa, software only), then retry (or set MUJOCO_GL=egl / osmesa)."
)


def ensure_headless_gl() -> str:
    """Select the OpenGL backend for MuJoCo (``MUJOCO_GL``) and return it; raise with install advice if none works
    (:mod:`prismatic.eval.headless_gl`: a backend the user set is kept, else EGL, then OSMesa)."""
    return select_gl_backend(_RENDER_HELP)


def import_metaworld() -> Any:
    """Import ``metaworld`` (registering its gymnasium ids) and its scripted experts, after choosing the GL backend.

    MuJoCo loads the backend named by ``MUJOCO_GL`` when it is first imported; a missing library then surfaces as
    an opaque error, which is turned into the install advice here.
    """
    ensure_headless_gl()
    try:
        import metaworld
        import metaworld.policies  # noqa: F401
    except ModuleNotFoundError:
        raise
    except Exception as e:
        backend = os.environ.get("MUJOCO_GL")
        raise RuntimeError(f"{_RENDER_HELP} (MUJOCO_GL={backend!r}: {type(e).__name__}: {e})") from e
    return metaworld


def mt1_seed(seed: int, split: Split) -> int:
    """The MT1 seed whose goals form ``split``: ``2 * seed`` for training, ``2 * seed + 1`` for evaluation."""
    if split not in ("train", "eval"):
        raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
    return 2 * seed + (split == "eval")


def instruction_for(task: str) -> str:
    """The natural-language instruction of ``task``; raises for a task without one."""
    if task not in TASK_INSTRUCTIONS:
        raise KeyError(f"no instruction for Meta-World task {task!r}; known tasks: {sorted(TASK_INSTRUCTIONS)}")
    return TASK_INSTRUCTIONS[task]


def to_env_action(action: np.ndarray) -> np.ndarray:
    """Dataset / policy action(s) ``[..., 4]`` (gripper 1 = open, 0 = closed) -> Meta-World action(s) in [-1, 1].

    xyz pass through (clipped); gripper ``g`` becomes the effort ``1 - 2 g`` (+1 = close), the inverse of
    :func:`from_env_action`.
    """
    action = np.asarray(action, dtype=np.float32)
    out = action.copy()
    out[..., 3] = 1.0 - 2.0 * action[..., 3]
    return np.clip(out, -1.0, 1.0)


def from_env_action(action: np.ndarray) -> np.ndarray:
    """Meta-World action(s) ``[..., 4]`` (gripper effort +1 = close) -> dataset convention (``(1 - effort) / 2``)."""
    out = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
    out[..., 3] = (1.0 - out[..., 3]) / 2.0
    return out


class MetaWorldEnv:
    """One Meta-World MT1 task: upright ``size``-px RGB frames, a language instruction, train or held-out goals.

    ``reset`` and ``step`` return observation dicts: ``image`` (uint8 ``[size, size, 3]``), ``proprio`` (float32
    ``[4]``: hand xyz and gripper opening in [0, 1], Meta-World's ``state[:4]``, the proprioceptive part of its
    39-D observation and what the dataset records as its state), ``sim_state`` (the whole 39-D state, which the
    scripted experts read) and, with ``wrist=True``, ``image_wrist`` (uint8 ``[size, size, 3]`` from
    :data:`WRIST_CAMERA`). ``primary=False`` leaves ``image`` out and renders nothing (physics only: for policies
    that read no pixels, such as the scripted expert and the random baseline; rendering is most of a step's cost, and
    it reads the simulation without changing it). Episodes end on success (``terminate_on_success``) or after
    ``max_steps`` (truncation). Use as a context manager or call ``close``.
    """

    def __init__(
        self,
        task: str,
        *,
        split: Split = "train",
        seed: int = 0,
        num_goals: int = 50,
        camera: str = DEFAULT_CAMERA,
        size: int = 128,
        max_steps: int | None = None,
        wrist: bool = False,
        primary: bool = True,
    ) -> None:
        import_metaworld()
        self.task, self.split, self.size, self.camera, self.wrist = task, split, size, camera, wrist
        self.primary = primary
        self.instruction = instruction_for(task)
        self.max_steps = max_steps or DEFAULT_MAX_STEPS.get(task, FALLBACK_MAX_STEPS)
        if not 0 < self.max_steps <= MAX_PATH_LENGTH:
            raise ValueError(f"max_steps must be in 1..{MAX_PATH_LENGTH} (Meta-World's limit), got {self.max_steps}")
        self.mt1_seed = mt1_seed(seed, split)
        # num_goals is always passed: Meta-World keeps the last value in a module global otherwise.
        self._env = gymnasium.make(
            "Meta-World/MT1",
            env_name=task,
            seed=self.mt1_seed,
            num_goals=num_goals,
            render_mode="rgb_array",
            camera_name=None if camera == "close" else camera,
            width=size,
            height=size,
            terminate_on_success=True,
            max_episode_steps=self.max_steps,
            disable_env_checker=True,
        )
        self._sim = self._env.unwrapped
        goal_wrapper = self._goal_wrapper()
        goal_wrapper.toggle_sample_tasks_on_reset(False)  # reset() picks goals itself, in order
        self._task_list = goal_wrapper.tasks
        self._next_goal = 0
        self.goal_index = -1
        self._viewer: Any = None
        self._rotate_180 = False if camera == "close" else self._camera_is_upside_down(camera)
        self._wrist_camera_id = self._camera_id(WRIST_CAMERA)

    # --- goals ---

    def _goal_wrapper(self) -> Any:
        """The Meta-World wrapper that holds the MT1 goal list (gymnasium wrappers do not forward attributes)."""
        env = self._env
        while not hasattr(env, "toggle_sample_tasks_on_reset"):
            env = env.env
        return env

    @property
    def num_goals(self) -> int:
        return len(self._task_list)

    def goal_vectors(self) -> np.ndarray:
        """``[num_goals, D]``: each goal's random vector (object and target positions), for checking the splits."""
        return np.stack([pickle.loads(t.data)["rand_vec"] for t in self._task_list])

    # --- episode ---

    def reset(self, goal_index: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode on goal ``goal_index`` (default: the next goal in order)."""
        self.goal_index = self._next_goal if goal_index is None else goal_index
        self._next_goal = (self.goal_index + 1) % self.num_goals
        self._sim.set_task(self._task_list[self.goal_index % self.num_goals])
        state, _ = self._env.reset()
        return self._observation(state)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply a Meta-World action (4-D, [-1, 1]); returns ``(obs, reward, terminated, truncated, info)``."""
        state, reward, terminated, truncated, info = self._env.step(np.asarray(action, dtype=np.float32))
        return self._observation(state), float(reward), bool(terminated), bool(truncated), info

    def _observation(self, state: np.ndarray) -> dict[str, np.ndarray]:
        obs = {
            "proprio": np.asarray(state[:4], dtype=np.float32),
            "sim_state": np.asarray(state, dtype=np.float64),
        }
        if self.primary:
            obs["image"] = self.render()
        if self.wrist:
            obs["image_wrist"] = self.render_wrist()
        return obs

    # --- rendering ---

    def _camera_id(self, camera: str) -> int:
        """The id of the model camera ``camera``; a ``ValueError`` when the model has none of that name."""
        import mujoco

        cam_id = mujoco.mj_name2id(self._sim.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise ValueError(f"Meta-World has no camera {camera!r}; use 'close' or one of the model's cameras")
        return cam_id

    def _camera_is_upside_down(self, camera: str) -> bool:
        """Whether the image up axis of the model camera ``camera`` points to the floor (true of ``corner*``)."""
        import mujoco

        cam_id = self._camera_id(camera)
        mujoco.mj_forward(self._sim.model, self._sim.data)
        return bool(self._sim.data.cam_xmat[cam_id].reshape(3, 3)[2, 1] < 0)

    def _init_viewer(self) -> Any:
        """Create the offscreen viewer with the fast settings and the chosen camera (before its first frame)."""
        import mujoco

        model = self._sim.model
        model.vis.quality.shadowsize = 0  # read when the viewer's MjrContext is created
        model.vis.quality.offsamples = 0
        try:
            viewer = self._sim.mujoco_renderer._get_viewer("rgb_array")
        except Exception as e:  # no usable GL context (e.g. a MUJOCO_GL the user set that does not work here)
            raise RuntimeError(f"{_RENDER_HELP} (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {e})") from e
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        if self.camera == "close":
            viewer.cam.lookat[:] = CLOSE_CAMERA["lookat"]
            for field in ("distance", "azimuth", "elevation"):
                setattr(viewer.cam, field, CLOSE_CAMERA[field])
        return viewer

    def render(self) -> np.ndarray:
        """The current frame, upright, uint8 ``[size, size, 3]``."""
        if self._viewer is None:
            self._viewer = self._init_viewer()
        self._viewer.make_context_current()
        frame = self._env.render()
        if self._rotate_180:
            frame = frame[::-1, ::-1]
        return np.ascontiguousarray(frame)

    def render_wrist(self) -> np.ndarray:
        """The current frame of the wrist camera (:data:`WRIST_CAMERA`), uint8 ``[size, size, 3]``.

        Drawn by the primary view's viewer, with its fast settings, by pointing its camera at the wrist camera for
        this one frame; the primary :meth:`render` points it back (gymnasium passes its camera id on every call).
        """
        if self._viewer is None:
            self._viewer = self._init_viewer()
        self._viewer.make_context_current()
        return np.ascontiguousarray(self._viewer.render(render_mode="rgb_array", camera_id=self._wrist_camera_id))

    def close(self) -> None:
        """Free the GL resources in this env's own context, then close the env.

        The MjrContext must be freed while its context is current: freed later by the garbage collector, with
        another env's context current, it would delete that env's framebuffer.
        """
        if self._viewer is not None:
            self._viewer.make_context_current()
            self._viewer.con.free()
            self._viewer = None
        self._env.close()

    def __enter__(self) -> MetaWorldEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
