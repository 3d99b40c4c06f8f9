"""The scripted LIBERO-Object experts: their phase logic on synthetic observations (a point-mass world that moves
the hand as LIBERO's OSC controller roughly does and carries the object while the fingers are closed on it), the
grip planning, the geometry helpers, and, under ``-m slow``, real episodes in the simulator (state only: no
cameras) plus one run of ``scripts/libero_experts.py``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from repo_scripts import load_script
from scipy.spatial.transform import Rotation

from prismatic.eval.libero.experts import (DOWN, GRASPS, GRIPPER_CLOSE, GRIPPER_OPEN, PHASES, ExpertConfig,
                                           PickPlaceExpert, mat_to_axis_angle, object_from_instruction, quat_to_mat,
                                           yaw_down)

INSTRUCTIONS = [f"pick up the {name} and place it in the basket" for name in
                ("alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup", "tomato sauce", "butter",
                 "milk", "chocolate pudding", "orange juice")]


def rotvec_to_mat(vec: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(vec).as_matrix()


def mat_to_quat(rot: np.ndarray) -> np.ndarray:
    """(x, y, z, w), robosuite's order (SciPy's too)."""
    return Rotation.from_matrix(rot).as_quat()


class PointWorld:
    """A kinematic stand-in for a LIBERO-Object scene: the hand moves 1 cm per unit of action (a lag of one step),
    turns 0.08 rad per unit, the fingers close in 6 steps; a closed hand within 1.5 cm of the object's grip point
    carries it; opened, the object drops to the floor (or into the basket). ``slip_at`` drops it at that step."""

    def __init__(self, obj: str = "cream_cheese", obj_pos=(0.05, -0.1, 0.009), basket=(0.0, 0.26, -0.005),
                 others: dict[str, tuple] | None = None, slip_at: int | None = None) -> None:
        self.obj, self.slip_at, self.t = obj, slip_at, 0
        self.eef, self.rot = np.array([-0.15, 0.0, 0.26]), DOWN.copy()
        self.pos, self.basket = np.array(obj_pos, dtype=float), np.array(basket, dtype=float)
        self.floor_z = self.pos[2]
        self.others = {k: np.array(v, dtype=float) for k, v in (others or {}).items()}
        self.closed, self.carried = 0, None

    def obs(self) -> dict[str, np.ndarray]:
        out = {"robot0_eef_pos": self.eef.copy(), "robot0_eef_quat": mat_to_quat(self.rot),
               "robot0_gripper_qpos": np.array([0.04, -0.04]) * (1 - self.closed / 6),
               f"{self.obj}_1_pos": self.pos.copy(), "basket_1_pos": self.basket.copy()}
        out.update({f"{k}_1_pos": v.copy() for k, v in self.others.items()})
        return out

    def step(self, action: np.ndarray) -> dict[str, np.ndarray]:
        assert action.shape == (7,) and np.all(np.abs(action) <= 1.0)
        self.t += 1
        self.eef = self.eef + 0.01 * action[:3]
        self.rot = rotvec_to_mat(0.08 * action[3:6]) @ self.rot
        self.closed = min(6, self.closed + 1) if action[6] > 0 else max(0, self.closed - 2)
        grip = self.pos + np.array([0.0, 0.0, GRASPS[self.obj].dz])
        if self.carried is None and self.closed == 6 and np.linalg.norm(grip[:2] - self.eef[:2]) < 0.025 \
                and abs(grip[2] - self.eef[2]) < 0.015:
            self.carried = self.pos - self.eef
        if self.carried is not None and (self.closed < 6 or self.t == self.slip_at):
            self.carried = None
            inside = np.all(np.abs(self.pos[:2] - self.basket[:2]) < 0.07)
            self.pos[2] = self.floor_z + (0.01 if inside else 0.0)
        if self.carried is not None:
            self.pos = self.eef + self.carried
        return self.obs()

    def in_basket(self) -> bool:
        return self.carried is None and bool(np.all(np.abs(self.pos[:2] - self.basket[:2]) < 0.07))


def run(world: PointWorld, expert: PickPlaceExpert, steps: int = 400) -> list[str]:
    phases, obs = [], world.obs()
    for _ in range(steps):
        action = expert.act(obs)
        phases.append(expert.phase)
        obs = world.step(action)
        if expert.phase == "done":
            break
    return phases


def order(phases: list[str]) -> list[str]:
    return [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]


def test_every_libero_object_instruction_has_an_expert() -> None:
    names = [object_from_instruction(text) for text in INSTRUCTIONS]
    assert sorted(names) == sorted(GRASPS)
    assert object_from_instruction("Pick the cream cheese and place it in the basket") == "cream_cheese"  # BDDL's
    with pytest.raises(ValueError, match="not a LIBERO-Object instruction"):
        object_from_instruction("open the top drawer of the cabinet")
    with pytest.raises(ValueError, match="no grasp for 'spam'"):
        PickPlaceExpert("spam")


def test_rotation_helpers() -> None:
    np.testing.assert_allclose(quat_to_mat(np.array([1.0, 0.0, 0.0, 0.0])), DOWN, atol=1e-12)  # x, y, z, w
    np.testing.assert_allclose(mat_to_axis_angle(rotvec_to_mat(np.array([0.1, -0.2, 0.3]))), [0.1, -0.2, 0.3],
                               atol=1e-9)
    half = mat_to_axis_angle(DOWN)
    np.testing.assert_allclose(np.abs(half), [np.pi, 0, 0], atol=1e-6)
    np.testing.assert_allclose(mat_to_axis_angle(np.eye(3)), np.zeros(3))
    np.testing.assert_allclose(yaw_down(np.pi / 2) @ np.array([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("name", sorted(GRASPS))
def test_phases_run_in_order_and_the_object_ends_in_the_basket(name: str) -> None:
    z = {"cream_cheese": 0.009, "butter": 0.009, "chocolate_pudding": 0.013}.get(name, 0.06)
    world = PointWorld(name, obj_pos=(0.05, -0.1, z))
    expert = PickPlaceExpert(name)
    phases = run(world, expert)
    assert order(phases) == list(PHASES)
    assert world.in_basket() and expert.attempts == 1
    assert len(phases) < 280  # the release's step limit for LIBERO-Object, with room for a learned policy
    carried = phases.index("carry")
    assert world.obs()["robot0_eef_pos"][2] > 0.2 and carried > phases.index("lift")


def test_gripper_opens_until_the_grasp_and_stays_closed_until_the_release() -> None:
    world, expert = PointWorld(), PickPlaceExpert("cream_cheese")
    obs, grips = world.obs(), []
    for _ in range(400):
        action = expert.act(obs)
        grips.append((expert.phase, action[6]))
        obs = world.step(action)
        if expert.phase == "done":
            break
    for phase, grip in grips:
        closed = phase in ("close", "lift", "carry", "lower")
        assert grip == (GRIPPER_CLOSE if closed else GRIPPER_OPEN), phase
    close = [p for p, _ in grips].count("close")
    assert close == ExpertConfig().close_steps


def test_a_slip_sends_the_expert_back_to_a_new_grasp() -> None:
    world, expert = PointWorld(slip_at=80), PickPlaceExpert("cream_cheese")
    phases = run(world, expert)
    first = order(phases)
    assert first[:4] == ["approach", "descend", "close", "lift"] and first.count("approach") == 2
    assert expert.attempts == 2 and world.in_basket() and phases[-1] == "done"


def test_it_gives_up_after_max_attempts() -> None:
    class Slippery(PointWorld):
        def step(self, action):
            obs = super().step(action)
            if self.carried is not None and self.eef[2] > 0.08:  # never lets it be lifted higher
                self.slip_at = self.t + 1
            return obs

    world, expert = Slippery(), PickPlaceExpert("cream_cheese", config=ExpertConfig(max_attempts=2))
    phases = run(world, expert)
    assert expert.attempts == 2 and phases[-1] == "done" and not world.in_basket()
    np.testing.assert_allclose(expert.act(world.obs())[:3], 0.0, atol=1e-12)  # done: holds still, open


def test_a_blocked_descent_closes_on_the_stall() -> None:
    class Blocked(PointWorld):  # something under the hand 1.5 cm above the grip point
        def step(self, action):
            obs = super().step(action)
            self.eef[2] = max(self.eef[2], 0.028)
            return obs

    world, expert = Blocked(), PickPlaceExpert("cream_cheese")
    phases = run(world, expert, steps=120)
    descend = phases.count("descend")
    assert "close" in phases and descend < ExpertConfig().move_timeout


def test_grip_plan_keeps_the_palm_off_tall_neighbours() -> None:
    free = PointWorld().obs()
    expert = PickPlaceExpert("cream_cheese")
    assert expert.plan_grasp(free) == (0.0, 0.0)
    crowded = PointWorld(others={"tomato_sauce": (0.1, -0.2, 0.038)}).obs()  # the can beside the box in task 1
    shift, yaw = expert.plan_grasp(crowded)
    assert shift < 0 and yaw == 0.0  # along the box, away from the can
    assert expert.grip_point(crowded)[0] == pytest.approx(0.05 + shift)
    low = PointWorld(others={"butter": (0.1, -0.2, 0.009)}).obs()  # a flat neighbour is no obstacle for the palm
    assert expert.plan_grasp(low) == (0.0, 0.0)
    can = PickPlaceExpert("alphabet_soup")
    beside = PointWorld("alphabet_soup", obj_pos=(0.05, -0.1, 0.038),
                        others={"milk": (0.05, -0.2, 0.07), "ketchup": (0.05, 0.0, 0.072)}).obs()
    assert can.plan_grasp(beside)[1] != 0.0  # a cylinder is held from another side instead


def test_a_turned_grip_is_reached_before_the_descent() -> None:
    world = PointWorld("alphabet_soup", obj_pos=(0.05, -0.1, 0.038),
                       others={"milk": (0.05, -0.2, 0.07), "ketchup": (0.05, 0.0, 0.072)})
    expert = PickPlaceExpert("alphabet_soup")
    obs = world.obs()
    while expert.phase != "descend":
        obs = world.step(expert.act(obs))
    assert np.linalg.norm(mat_to_axis_angle(yaw_down(expert.yaw) @ world.rot.T)) < ExpertConfig().yaw_tol
    run(world, expert)
    assert world.in_basket()


def test_release_puts_the_held_object_over_the_basket_centre() -> None:
    world = PointWorld(others={"tomato_sauce": (0.1, -0.2, 0.038)})  # gripped off-centre
    expert = PickPlaceExpert("cream_cheese")
    obs = world.obs()
    while expert.phase != "release":
        obs = world.step(expert.act(obs))
    assert expert.shift != 0.0
    np.testing.assert_allclose(obs["cream_cheese_1_pos"][:2], world.basket[:2], atol=0.015)


def test_reset_starts_a_new_episode() -> None:
    world, expert = PointWorld(), PickPlaceExpert("cream_cheese")
    run(world, expert)
    expert.reset()
    assert (expert.phase, expert.phase_steps, expert.attempts) == ("approach", 0, 1)
    world2 = PointWorld(obj_pos=(0.06, -0.09, 0.009))
    run(world2, expert)
    assert world2.in_basket()


# --- the real simulator --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def object_suite():
    from prismatic.eval.libero.suites import LiberoSuite, LiberoUnavailableError

    try:
        return LiberoSuite("libero_object")
    except (LiberoUnavailableError, ImportError) as exc:
        pytest.skip(f"LIBERO cannot run here: {exc}")


@pytest.mark.slow
@pytest.mark.parametrize("task_index", [1, 4], ids=["cream_cheese", "ketchup"])
def test_expert_succeeds_in_the_simulator(object_suite, task_index: int) -> None:
    from prismatic.eval.libero.experts import make_expert_env, reset_placement, run_expert_episode

    task = object_suite.task(task_index)
    env = make_expert_env(task)
    try:
        first = reset_placement(env, 0)["basket_1_pos"].copy()
        assert not np.allclose(reset_placement(env, 1)["basket_1_pos"], first)  # seeds move the objects
        np.testing.assert_allclose(reset_placement(env, 0)["basket_1_pos"], first)  # and reproduce them
        for seed in (0, 1):
            expert = PickPlaceExpert.for_instruction(task.instruction)
            result = run_expert_episode(env, expert, seed)
            assert result.success, (seed, result)
            assert result.steps < 200 and result.attempts == 1
    finally:
        env.close()


@pytest.mark.slow
def test_expert_acts_the_same_with_cameras(object_suite) -> None:
    """The expert reads the state only: the same placement with 64 px cameras gets the same episode (the actions
    agree to round-off: from first contact the two models' solver results differ in the 8th digit)."""
    from prismatic.eval.libero.experts import make_expert_env, run_expert_episode

    task = object_suite.task(6)
    runs = []
    for size in (0, 64):
        env, actions = make_expert_env(task, camera_size=size), []
        try:
            if size:
                assert env.env.use_camera_obs
            result = run_expert_episode(env, PickPlaceExpert.for_instruction(task.instruction), 2,
                                        on_step=lambda obs, action: actions.append(action))
        finally:
            env.close()
        runs.append((result.success, result.steps, np.array(actions)))
    assert runs[0][0] and runs[0][:2] == runs[1][:2]
    np.testing.assert_allclose(runs[0][2], runs[1][2], atol=1e-3)


@pytest.mark.slow
def test_cli_writes_the_table(object_suite, tmp_path) -> None:
    cli = load_script("scripts/libero_experts.py")
    summary = cli.main(["--tasks", "8", "--episodes", "1", "--seed-start", "3", "--out", str(tmp_path)])
    assert summary["tasks"]["8"]["successes"] == 1
    record = json.loads((tmp_path / "episodes.jsonl").read_text())
    assert record["seed"] == 3 and record["object"] == "chocolate_pudding"
    table = (tmp_path / "summary.md").read_text()
    assert "| 8: pick up the chocolate pudding and place it in the basket | 1 / 1 |" in table
    assert cli.main(["--tasks", "8", "--episodes", "1", "--seed-start", "3", "--out", str(tmp_path)]) == summary


@pytest.mark.slow
def test_the_arm_start_noise_is_the_stored_states_and_leaves_the_placements_alone(object_suite) -> None:
    """The benchmark's stored initial states start the arm off its rest pose (robosuite's N(0, 0.02 rad) per
    joint); ``set_arm_start_noise`` makes a placement reset do the same, seeded with the placement and drawing
    the same numbers, so the objects land where they land without it and the expert still succeeds."""
    from prismatic.eval.libero.experts import (ARM_START_NOISE, make_expert_env, reset_placement,
                                               run_expert_episode, set_arm_start_noise)

    task = object_suite.task(8)
    env = make_expert_env(task)
    try:
        robot = env.env.robots[0]
        arm = robot._ref_joint_pos_indexes
        rest = np.asarray(robot.init_qpos)

        def start(seed: int) -> tuple[np.ndarray, np.ndarray]:
            obs = reset_placement(env, seed)
            return env.sim.data.qpos[arm].copy(), obs["basket_1_pos"].copy()

        stored = []
        for i in range(20):
            env.reset()
            env.set_init_state(task.init_states[i])
            stored.append(env.sim.data.qpos[arm] - rest)
        assert 0.01 < np.std(stored) < 0.03  # the benchmark's episodes start off the rest pose
        still = [start(s) for s in range(20)]
        assert all(np.allclose(q, rest) for q, _ in still)  # the harness's environment: always the rest pose
        set_arm_start_noise(env, ARM_START_NOISE)
        jittered = [start(s) for s in range(20)]
        offsets = np.stack([q - rest for q, _ in jittered])
        assert 0.01 < offsets.std() < 0.03 and not np.allclose(offsets[0], offsets[1])
        np.testing.assert_allclose(start(3)[0], jittered[3][0])  # the seed reproduces the arm's start
        for (_, basket), (_, moved_basket) in zip(still, jittered):
            np.testing.assert_allclose(basket, moved_basket, atol=1e-6)  # and leaves the placement as it was
        expert = PickPlaceExpert.for_instruction(task.instruction)
        assert run_expert_episode(env, expert, 0).success
        with pytest.raises(ValueError, match="standard deviation"):
            set_arm_start_noise(env, -0.1)
    finally:
        env.close()
