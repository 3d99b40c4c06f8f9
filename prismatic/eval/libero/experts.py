"""Scripted experts for LIBERO-Object: pick the named grocery item up and drop it into the basket.

The expert reads only state observations (``<object>_<n>_pos`` of every object, the basket's included,
``robot0_eef_pos`` / ``robot0_eef_quat``), never a camera, so it acts the same whether the environment renders
frames or not. It returns LIBERO's 7-D OSC_POSE action: a delta position (world frame; 1 = 5 cm of controller
target), a delta axis-angle rotation (world frame; 1 = 0.5 rad) and the gripper (-1 open, +1 close).

The ten objects stand upright on the floor at a fixed yaw (LIBERO-Object samples positions only), and the
Panda's fingers close along world y with the hand pointing down. What differs between them is the height:
flat boxes (cream cheese, butter, chocolate pudding, 2-3 cm) are pinched just above the floor, tall bottles and
cartons (13-15 cm) near their top so the palm clears the cap; :data:`GRASPS` holds that per object. The palm is
21 cm long, so beside a flat box it would land on a can: each grasp is planned on the observed scene
(:meth:`PickPlaceExpert.plan_grasp`: shift along the box, or turn the hand about a can or bottle). One
:class:`PickPlaceExpert` then runs the same phases for every object (approach above, descend, close, lift,
carry over the basket, lower, open, retreat) and grasps again when the object slips out of the hand.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Optional

import numpy as np

from prismatic.eval.libero.policy import NOOP_ACTION, NUM_STEPS_WAIT
from prismatic.eval.libero.suites import MAX_STEPS, LiberoTask, _benchmark_module, make_env

#: LIBERO's gripper commands
GRIPPER_OPEN, GRIPPER_CLOSE = -1.0, 1.0
#: the hand pointing straight down, fingers closing along world y: the start pose of every LIBERO task
DOWN = np.diag([1.0, -1.0, -1.0])
#: the basket's rim height above its body origin, and the floor clearance the carried object keeps over it
BASKET_RIM = 0.145
RIM_CLEARANCE = 0.04


@dataclass(frozen=True)
class Grasp:
    """How to hold one object, relative to its body origin (about its centre for these objects).

    ``dz`` is the grip-site height above the origin; ``below`` how far the object's base hangs under the grip
    site once held (it sets the carry and release heights). ``shifts`` (metres along world x, the long side of
    the boxes) and ``yaws`` (radians about the vertical; 0: fingers close along world y) are the grips the
    expert may choose from to keep the hand off the neighbouring objects (:meth:`PickPlaceExpert.plan_grasp`)."""

    dz: float
    below: float
    shifts: tuple[float, ...] = (0.0,)
    yaws: tuple[float, ...] = (0.0,)


#: cylinders may be held from any side; bottles' necks and cartons fit the open hand (6.4 cm between the finger
#: links) across either side; the boxes only across their 4-4.6 cm side, but anywhere along their 8 cm one
ANY_SIDE = tuple(np.deg2rad(a) for a in (0, 30, -30, 60, -60, 90))
TWO_SIDES = (0.0, np.pi / 2)
BOTTLE = (0.0, np.pi / 2, np.pi / 4, -np.pi / 4)
ALONG_BOX = (0.0, 0.01, -0.01, 0.02, -0.02)

#: per object: flat boxes pinched 3-4 mm above their centre (the finger tips touch the floor with the grip site
#: about 9 mm up); cans at their middle; bottles and cartons high, with the grip site about 3 cm under their top,
#: since the palm sits 3.3 cm above the grip site and pressing it on the cap stalls the descent and shoves the
#: bottle. The tops, above the body origin: ketchup / salad dressing 7.3 cm, bbq sauce 5.2, milk / orange juice 6.1.
GRASPS: dict[str, Grasp] = {
    "alphabet_soup": Grasp(dz=0.005, below=0.045, yaws=ANY_SIDE),
    "tomato_sauce": Grasp(dz=0.005, below=0.045, yaws=ANY_SIDE),
    "cream_cheese": Grasp(dz=0.004, below=0.015, shifts=ALONG_BOX),
    "butter": Grasp(dz=0.004, below=0.015, shifts=ALONG_BOX),
    "chocolate_pudding": Grasp(dz=0.003, below=0.018, shifts=ALONG_BOX),
    "milk": Grasp(dz=0.03, below=0.10, yaws=TWO_SIDES),
    "orange_juice": Grasp(dz=0.03, below=0.10, yaws=TWO_SIDES),
    "ketchup": Grasp(dz=0.044, below=0.12, yaws=BOTTLE),
    "salad_dressing": Grasp(dz=0.044, below=0.12, yaws=BOTTLE),
    "bbq_sauce": Grasp(dz=0.022, below=0.08, yaws=BOTTLE),
}

#: every LIBERO-Object object as the hand sees it from above: half extents along world x and y, and the height
#: of its top above its body origin (measured on the collision geometry as placed, upright, fixed yaw)
FOOTPRINTS: dict[str, tuple[float, float, float]] = {
    "alphabet_soup": (0.032, 0.032, 0.038), "tomato_sauce": (0.032, 0.031, 0.038),
    "cream_cheese": (0.041, 0.022, 0.009), "butter": (0.038, 0.020, 0.008), "chocolate_pudding": (0.040, 0.023, 0.014),
    "milk": (0.027, 0.027, 0.061), "orange_juice": (0.027, 0.027, 0.061), "ketchup": (0.019, 0.028, 0.073),
    "salad_dressing": (0.018, 0.027, 0.073), "bbq_sauce": (0.015, 0.024, 0.052), "basket": (0.079, 0.085, 0.145),
}
#: an object missing from FOOTPRINTS is taken to be this big
DEFAULT_FOOTPRINT = (0.035, 0.035, 0.08)


@dataclass(frozen=True)
class HandModel:
    """The open Panda hand around its grip site, in its own frame (fingers closing along local y): the palm is
    ``palm_x`` x ``palm_y`` (half extents) from ``palm_z`` above the grip site up; each finger link is ``finger_x``
    wide, between ``finger_y`` from the centre, reaching ``finger_z`` below the grip site."""

    palm_x: float = 0.04
    palm_y: float = 0.105
    palm_z: float = 0.024
    finger_x: float = 0.013
    finger_y: tuple[float, float] = (0.032, 0.068)
    finger_z: float = 0.013
    margin: float = 0.008

    def collisions(self, grip: np.ndarray, yaw: float, neighbours: list[tuple[np.ndarray, tuple]]) -> int:
        """How many points of the neighbours' footprints (a 9 x 9 grid each, grown by ``margin``) the hand
        would sit on, or fingers hit, with its grip site at ``grip`` turned by ``yaw``."""
        c, s = np.cos(yaw), np.sin(yaw)
        grid = np.linspace(-1.0, 1.0, 9)
        hits = 0
        for pos, (hx, hy, top) in neighbours:
            top_z = pos[2] + top + self.margin
            gx, gy = np.meshgrid(pos[0] + grid * (hx + self.margin), pos[1] + grid * (hy + self.margin))
            dx, dy = gx.ravel() - grip[0], gy.ravel() - grip[1]
            lx, ly = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
            if top_z > grip[2] + self.palm_z:
                hits += int(np.sum((lx < self.palm_x) & (ly < self.palm_y)))
            elif top_z > grip[2] - self.finger_z:
                hits += int(np.sum((lx < self.finger_x) & (ly > self.finger_y[0]) & (ly < self.finger_y[1])))
        return hits


def object_from_instruction(instruction: str) -> str:
    """The object a LIBERO-Object instruction names, as its observation prefix: ``"pick up the ketchup and place
    it in the basket"`` -> ``"ketchup"``. Raises ``ValueError`` for an instruction of another shape."""
    match = re.fullmatch(r"\s*pick (?:up )?the (.+?) and place it in the basket\s*", instruction.lower())
    if match is None:
        raise ValueError(f"not a LIBERO-Object instruction: {instruction!r}")
    return match.group(1).strip().replace(" ", "_")


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a robosuite quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def mat_to_axis_angle(rot: np.ndarray) -> np.ndarray:
    """Axis-angle vector (axis times angle in radians) of a rotation matrix."""
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:  # a half turn: the axis is the column of rot + I with the largest norm
        sym = rot + np.eye(3)
        axis = sym[:, int(np.argmax(np.linalg.norm(sym, axis=0)))]
        return axis / np.linalg.norm(axis) * angle
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return axis / (2.0 * np.sin(angle)) * angle


def yaw_down(yaw: float) -> np.ndarray:
    """The pointing-down hand turned by ``yaw`` radians about the world vertical."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ DOWN


@dataclass
class ExpertConfig:
    """Gains and thresholds shared by every object (distances in metres, angles in radians, counts in steps)."""

    pos_gain: float = 12.0          # action per metre of position error (then clipped to [-1, 1])
    rot_gain: float = 2.0           # action per radian of orientation error
    hover: float = 0.08             # approach height above the grip point
    carry_min: float = 0.22         # lowest carry height of the grip site
    reach_tol: float = 0.012        # position error that ends a move
    yaw_tol: float = 0.08           # orientation error under which the hand may descend
    grasp_tol: float = 0.006        # position error that ends the descent
    close_steps: int = 12           # gripper closing time before lifting
    open_steps: int = 10            # gripper opening time before retreating
    move_timeout: int = 80          # steps after which a move counts as done anyway
    stall_steps: int = 6            # steps of (almost) no hand motion that end the descent: it is blocked
    stall_speed: float = 0.0008     # hand motion per step under which it counts as still
    slip_dist: float = 0.04         # object-to-hand drift (from the grasp) that means it slipped
    max_attempts: int = 3           # grasps tried before giving up (then the expert only holds still)


PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat", "done")


@dataclass
class PickPlaceExpert:
    """Phase machine for one LIBERO-Object episode: call :meth:`act` with every observation (from ``reset`` on)
    and send its action. ``phase`` says where it is; ``attempts`` counts grasps."""

    obj: str
    grasp: Grasp | None = None
    config: ExpertConfig = field(default_factory=ExpertConfig)
    hand: HandModel = field(default_factory=HandModel)
    phase: str = "approach"
    phase_steps: int = 0
    attempts: int = 1
    shift: float = 0.0
    yaw: float = 0.0
    _planned: bool = False
    _hold_offset: np.ndarray | None = None
    _last_eef: np.ndarray | None = None
    _still: int = 0

    def __post_init__(self) -> None:
        if self.grasp is None:
            if self.obj not in GRASPS:
                raise ValueError(f"no grasp for {self.obj!r}; known objects: {', '.join(sorted(GRASPS))}")
            self.grasp = GRASPS[self.obj]

    @classmethod
    def for_instruction(cls, instruction: str, config: ExpertConfig | None = None) -> "PickPlaceExpert":
        """The expert for the object a LIBERO-Object instruction names."""
        return cls(object_from_instruction(instruction), config=config or ExpertConfig())

    def reset(self) -> None:
        """Back to the first phase, for a new episode."""
        self.phase, self.phase_steps, self.attempts = "approach", 0, 1
        self._hold_offset = self._last_eef = None
        self._still, self._planned = 0, False

    # --- geometry read off the observation ---------------------------------------------------------------

    def neighbours(self, obs: Mapping[str, Any]) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
        """Every other object the observation places (``<name>_<n>_pos``, basket included), with its footprint."""
        out = []
        for key, value in obs.items():
            match = re.fullmatch(r"(.+)_(\d+)_pos", key)
            if match is None or key.startswith("robot") or key == f"{self.obj}_1_pos":
                continue
            out.append((np.asarray(value, dtype=np.float64), FOOTPRINTS.get(match.group(1), DEFAULT_FOOTPRINT)))
        return out

    def plan_grasp(self, obs: Mapping[str, Any]) -> tuple[float, float]:
        """The grip (shift along x, yaw) of the object's :class:`Grasp` choices on which the open hand touches
        the fewest neighbours (a palm 21 cm long lands on a tall can beside a flat box otherwise), preferring
        the plainest grip among equals; stored in ``shift`` / ``yaw``."""
        base = np.asarray(obs[f"{self.obj}_1_pos"], dtype=np.float64) + np.array([0.0, 0.0, self.grasp.dz])
        others = self.neighbours(obs)
        options = [(self.hand.collisions(base + np.array([dx, 0.0, 0.0]), yaw, others), i + j, dx, yaw)
                   for i, dx in enumerate(self.grasp.shifts) for j, yaw in enumerate(self.grasp.yaws)]
        _, _, self.shift, self.yaw = min(options, key=lambda o: (o[0], o[1]))
        self._planned = True
        return self.shift, self.yaw

    def grip_point(self, obs: Mapping[str, Any]) -> np.ndarray:
        """Where the grip site should be to hold the object, from the object's observed position."""
        return np.asarray(obs[f"{self.obj}_1_pos"], dtype=np.float64) + np.array([self.shift, 0.0, self.grasp.dz])

    def carry_height(self, obs: Mapping[str, Any]) -> float:
        """Grip-site height that keeps the held object's base :data:`RIM_CLEARANCE` over the basket rim."""
        rim = float(obs["basket_1_pos"][2]) + BASKET_RIM
        return max(self.config.carry_min, rim + RIM_CLEARANCE + self.grasp.below)

    def release_point(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The grip site's target that puts the held object over the basket's centre, its base 2.5 cm above the
        basket's floor, or as low as the hand (2.4 cm above the grip site at its lowest, 21 cm long) may go without
        touching the rim: a tall object dropped from high topples against the wall and takes long to settle."""
        basket = np.asarray(obs["basket_1_pos"], dtype=np.float64)
        rim = basket[2] + BASKET_RIM
        z = max(basket[2] + 0.025 + self.grasp.below, rim - 0.01)
        offset = np.zeros(3) if self._hold_offset is None else self._hold_offset  # the object over the centre
        return np.array([basket[0] - offset[0], basket[1] - offset[1], z])

    # --- control ----------------------------------------------------------------------------------------

    def _rot_error(self, obs: Mapping[str, Any]) -> np.ndarray:
        """World-frame axis-angle from the hand's orientation to the planned one (pointing down, turned by yaw)."""
        return mat_to_axis_angle(yaw_down(self.yaw) @ quat_to_mat(obs["robot0_eef_quat"]).T)

    def _move(self, obs: Mapping[str, Any], target: np.ndarray, gripper: float) -> np.ndarray:
        """Proportional step toward ``target`` with the hand held at the planned orientation."""
        cfg = self.config
        pos_err = target - np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        rot_err = self._rot_error(obs)
        return np.concatenate([np.clip(pos_err * cfg.pos_gain, -1.0, 1.0),
                               np.clip(rot_err * cfg.rot_gain, -1.0, 1.0), [gripper]])

    def _goto(self, phase: str) -> None:
        self.phase, self.phase_steps, self._still = phase, 0, 0

    def _held(self, obs: Mapping[str, Any]) -> bool:
        """Whether the object still moves with the hand (its offset from the grip site is as at the grasp)."""
        offset = np.asarray(obs[f"{self.obj}_1_pos"]) - np.asarray(obs["robot0_eef_pos"])
        return self._hold_offset is None or np.linalg.norm(offset - self._hold_offset) < self.config.slip_dist

    def target(self, obs: Mapping[str, Any]) -> tuple[np.ndarray, float]:
        """Where the grip site heads in the current phase, and the gripper command."""
        cfg, eef = self.config, np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        if self.phase == "approach":  # over the grip point at hover height, open; first up when far away
            grip = self.grip_point(obs)
            target = grip + np.array([0.0, 0.0, cfg.hover])
            if np.linalg.norm(grip[:2] - eef[:2]) > 0.05:
                target[2] = max(target[2], eef[2])
            return target, GRIPPER_OPEN
        if self.phase == "descend":
            return self.grip_point(obs), GRIPPER_OPEN
        if self.phase == "close":  # still over the grip point while the fingers close
            return self.grip_point(obs), GRIPPER_CLOSE
        if self.phase == "lift":  # straight up
            return np.array([eef[0], eef[1], self.carry_height(obs)]), GRIPPER_CLOSE
        if self.phase == "carry":  # over the basket at the carry height
            release = self.release_point(obs)
            return np.array([release[0], release[1], self.carry_height(obs)]), GRIPPER_CLOSE
        if self.phase == "lower":
            return self.release_point(obs), GRIPPER_CLOSE
        if self.phase == "release":
            return self.release_point(obs), GRIPPER_OPEN
        if self.phase == "retreat":  # straight up, open, out of the basket
            return np.array([eef[0], eef[1], self.carry_height(obs)]), GRIPPER_OPEN
        return eef, GRIPPER_OPEN  # done: hold still

    def next_phase(self, obs: Mapping[str, Any]) -> str | None:
        """The phase to switch to if the current one is finished on this observation, else None."""
        cfg, eef = self.config, np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        if self.phase in ("lift", "carry", "lower") and not self._held(obs):
            return "done" if self.attempts >= cfg.max_attempts else "approach"
        if self.phase == "done":
            return None
        target, _ = self.target(obs)
        err = target - eef
        timed_out = self.phase_steps >= cfg.move_timeout
        stalled = self._still >= cfg.stall_steps
        if self.phase == "approach":
            turned = np.linalg.norm(self._rot_error(obs)) < cfg.yaw_tol
            there = np.linalg.norm(err[:2]) < cfg.reach_tol and abs(err[2]) < 0.03
            return "descend" if there and turned or timed_out else None
        if self.phase == "descend":
            blocked = stalled and abs(err[2]) < 0.03
            return "close" if np.linalg.norm(err) < cfg.grasp_tol or blocked or timed_out else None
        if self.phase == "close":
            return "lift" if self.phase_steps >= cfg.close_steps else None
        if self.phase == "lift":
            return "carry" if err[2] < 2 * cfg.reach_tol or timed_out else None
        if self.phase == "carry":
            return "lower" if np.linalg.norm(err[:2]) < cfg.reach_tol or timed_out else None
        if self.phase == "lower":
            return "release" if np.linalg.norm(err) < cfg.reach_tol or stalled or timed_out else None
        if self.phase == "release":
            return "retreat" if self.phase_steps >= cfg.open_steps else None
        return "done" if err[2] < cfg.reach_tol or timed_out else None  # retreat

    def _enter(self, phase: str, obs: Mapping[str, Any]) -> None:
        if phase == "approach":
            if self.phase != "approach":  # a slip: a new grasp, planned on the scene as it is now
                self.attempts += 1
            self.plan_grasp(obs)
        if phase == "lift":
            self._hold_offset = np.asarray(obs[f"{self.obj}_1_pos"]) - np.asarray(obs["robot0_eef_pos"])
        self._goto(phase)

    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The 7-D action for this observation: first the phase moves on if this observation finishes it, then
        the action is the (new) phase's, so ``phase`` after the call names the phase the action belongs to."""
        eef = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
        moved = np.inf if self._last_eef is None else float(np.linalg.norm(eef - self._last_eef))
        self._still = self._still + 1 if moved < self.config.stall_speed else 0
        self._last_eef = eef.copy()
        if not self._planned:
            self.plan_grasp(obs)
        for _ in range(len(PHASES)):  # a phase may be finished on arrival (e.g. already over the basket)
            phase = self.next_phase(obs)
            if phase is None:
                break
            self._enter(phase, obs)
        self.phase_steps += 1
        target, gripper = self.target(obs)
        return self._move(obs, target, gripper)


# --- episodes ----------------------------------------------------------------------------------------------

#: the harness's settle time: no-op steps after a reset before the policy acts (objects drop onto the floor)
SETTLE_STEPS = NUM_STEPS_WAIT
SETTLE_ACTION = NOOP_ACTION  # still, gripper open


def settle(env: Any, obs: dict[str, Any], settle_steps: int = SETTLE_STEPS) -> dict[str, Any]:
    """``settle_steps`` no-op steps after a reset (``obs``: the reset's observation); the observation after them."""
    for _ in range(settle_steps):
        obs, _, _, _ = env.step(list(SETTLE_ACTION))
    return obs


def start_from_state(env: Any, init_state: np.ndarray, settle_steps: int = SETTLE_STEPS) -> dict[str, Any]:
    """An episode's start as the harness makes it: reset, load the stored ``init_state``, ``settle_steps`` no-op
    steps; returns the observation after them."""
    env.reset()
    return settle(env, env.set_init_state(init_state), settle_steps)


#: The arm's start noise of LIBERO's stored initial states: they were made by its task environments, whose default
#: is robosuite's initialization noise, N(0, 0.02 rad) on every arm joint (measured: per-joint sd 0.015-0.025 rad over
#: the first 50 states of LIBERO-Object task 8), while the ``ControlEnv`` the harness and the experts build resets
#: the arm to the same pose every time. Demonstrations collected with it start as the benchmark's episodes do.
ARM_START_NOISE = 0.02


def set_arm_start_noise(env: Any, sd: float) -> None:
    """Make each later ``reset`` of ``env`` (either kind :func:`make_expert_env` builds) start the arm at its
    rest pose plus N(0, ``sd``) radians on each joint (drawn from NumPy's global generator, as the placements are)."""
    if sd < 0:
        raise ValueError(f"the arm's start noise is a standard deviation in radians, >= 0; got {sd}")
    inner = env.env
    for config in inner.robot_configs:  # what a hard reset builds its robots from
        config["initialization_noise"] = {"magnitude": float(sd), "type": "gaussian"}
    for robot in inner.robots:  # and the robots of a soft one
        robot.initialization_noise = {"magnitude": float(sd), "type": "gaussian"}


def make_expert_env(task: LiberoTask, camera_size: int = 0) -> Any:
    """The task's environment: with ``camera_size`` 0, LIBERO's ``ControlEnv`` without cameras or an offscreen
    renderer (state observations only, about 10 ms a step instead of 0.14 s); otherwise the harness's
    environment (:func:`~prismatic.eval.libero.suites.make_env`) with ``camera_size`` square cameras."""
    if camera_size:
        return make_env(task, camera_size)
    _benchmark_module()  # LIBERO importable (else the install hint), robosuite's notices kept quiet
    from libero.libero.envs.env_wrapper import ControlEnv

    return ControlEnv(bddl_file_name=task.bddl_file, use_camera_obs=False, has_offscreen_renderer=False)


def reset_placement(env: Any, seed: int) -> dict[str, Any]:
    """A random placement: LIBERO samples every object's position in its BDDL region (and the basket's) from
    NumPy's global generator, so seeding it before ``reset`` makes placement ``seed`` reproducible. Never the
    benchmark's stored initial states, which stay for evaluation."""
    env.seed(seed)
    return env.reset()


@dataclass(frozen=True)
class EpisodeResult:
    """How an expert episode ended: success (the environment's ``done``), the expert's steps (after the settle
    steps), its grasp attempts, its last phase and the wall-clock seconds (reset included)."""

    success: bool
    steps: int
    attempts: int
    phase: str
    seconds: float


def run_expert_episode(env: Any, expert: PickPlaceExpert, seed: int, max_steps: int = MAX_STEPS["libero_object"],
                       settle_steps: int = SETTLE_STEPS,
                       on_step: Optional[Callable[[dict[str, Any], np.ndarray], None]] = None,
                       init_state: Optional[np.ndarray] = None, action_noise: float = 0.0,
                       rng: Optional[np.random.Generator] = None) -> EpisodeResult:
    """One episode from placement ``seed`` (or, given ``init_state``, from that stored state, as the harness starts
    an evaluation episode): reset, ``settle_steps`` no-op steps (as the harness), then the expert until the
    environment reports success or ``max_steps`` (the release's limit for LIBERO-Object). ``on_step(obs, action)``
    sees each observation the expert acted on and its action (for recording).

    ``action_noise`` > 0 (DART, Laskey et al. 2017): the robot executes the expert's position command plus Gaussian
    noise of that std (from ``rng``; clipped to [-1, 1]) while ``on_step`` sees the expert's own action, so the
    recorded demonstrations show the expert correcting from states a little off its path."""
    if action_noise < 0:
        raise ValueError(f"action_noise is a standard deviation, >= 0; got {action_noise}")
    if action_noise > 0 and rng is None:
        raise ValueError("action_noise needs rng (a numpy Generator), so that the noise is reproducible")
    start = time.perf_counter()
    expert.reset()
    if init_state is None:
        obs = settle(env, reset_placement(env, seed), settle_steps)
    else:
        obs = start_from_state(env, init_state, settle_steps)
    done, steps = False, 0
    while steps < max_steps and not done:
        action = expert.act(obs)
        if on_step is not None:
            on_step(obs, action)
        executed = action
        if action_noise > 0:
            executed = action.copy()
            executed[:3] = np.clip(executed[:3] + rng.normal(0.0, action_noise, 3), -1.0, 1.0)
        obs, _, done, _ = env.step(executed.tolist())
        steps += 1
    success = bool(done) or bool(env.check_success())
    return EpisodeResult(success, steps, expert.attempts, expert.phase, time.perf_counter() - start)
