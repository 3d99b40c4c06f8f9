"""Every registered OXE / LIBERO transform on a synthetic trajectory in that dataset's raw RLDS layout.

``RAW_LAYOUTS`` spells out each dataset's per-step features as published (observation keys, action layout,
step-level language); ``make_raw`` fills them with random values, and the per-dataset tests then pin the parts
whose conventions matter (gripper mapping, slicing, rotation conversion, language) to hand-computed numbers.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
import pytest

from prismatic.vla.datasets.oxe import OXE_DATASET_CONFIGS, OXE_STANDARDIZATION_TRANSFORMS, StateEncoding
from prismatic.vla.datasets.oxe.configs import OXE_CONFIGS
from prismatic.vla.datasets.pipeline.tf_setup import tf

T = 6
INSTRUCTION = "put the carrot in the pot"
IMAGE, TEXT, CODEPOINTS = "image", "text", "codepoints"  # encoded image / tf.string / int32 UTF-8 code points
ENCODED_IMAGE = b"\xff\xd8 encoded jpeg"


def f32(*shape: int) -> tuple[str, tuple[int, ...]]:
    return ("float32", shape)


def i32(*shape: int) -> tuple[str, tuple[int, ...]]:
    return ("int32", shape)


BOOL = ("bool", ())

_FRACTAL_ACTION = {
    "world_vector": f32(3),
    "rotation_delta": f32(3),
    "gripper_closedness_action": f32(1),
    "terminate_episode": i32(3),
    "base_displacement_vector": f32(2),
    "base_displacement_vertical_rotation": f32(1),
}
_LIBERO = {
    "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(8), "joint_state": f32(7)},
    "action": f32(7),
    "language_instruction": TEXT,
}

#: dataset -> raw per-step layout: {"observation": {...}, "action": spec | {...}, top-level step keys, metadata}
RAW_LAYOUTS: dict[str, dict[str, Any]] = {
    "fractal20220817_data": {
        "observation": {
            "image": IMAGE,
            "base_pose_tool_reached": f32(7),
            "gripper_closed": f32(1),
            "natural_language_instruction": TEXT,
            "natural_language_embedding": f32(512),
        },
        "action": _FRACTAL_ACTION,
    },
    "kuka": {
        "observation": {
            "image": IMAGE,
            "clip_function_input/base_pose_tool_reached": f32(7),
            "clip_function_input/workspace_bounds": f32(3, 3),
            "gripper_closed": f32(1),
            "height_to_bottom": f32(1),
            "task_id": f32(1),
            "natural_language_instruction": TEXT,
        },
        "action": _FRACTAL_ACTION,
    },
    "bridge_orig": {
        "observation": {"image_0": IMAGE, "image_1": IMAGE, "image_2": IMAGE, "image_3": IMAGE, "state": f32(7)},
        "action": f32(7),
        "language_instruction": TEXT,
        "episode_metadata": {"file_path": TEXT},
    },
    "bridge_oxe": {
        "observation": {
            "image": IMAGE,
            "image_1": IMAGE,
            "image_2": IMAGE,
            "image_3": IMAGE,
            "state": f32(7),
            "natural_language_instruction": TEXT,
        },
        "action": {"world_vector": f32(3), "rotation_delta": f32(3), "open_gripper": BOOL, "terminate_episode": f32()},
    },
    "taco_play": {
        "observation": {
            "rgb_static": IMAGE,
            "rgb_gripper": IMAGE,
            "depth_static": f32(150, 200),
            "depth_gripper": f32(84, 84),
            "robot_obs": f32(15),
            "natural_language_instruction": TEXT,
            "structured_language_instruction": TEXT,
        },
        "action": {
            "actions": f32(7),
            "rel_actions_world": f32(7),
            "rel_actions_gripper": f32(7),
            "terminate_episode": f32(),
        },
    },
    "jaco_play": {
        "observation": {
            "image": IMAGE,
            "image_wrist": IMAGE,
            "end_effector_cartesian_pos": f32(7),
            "end_effector_cartesian_velocity": f32(6),
            "joint_pos": f32(8),
            "natural_language_instruction": TEXT,
        },
        "action": {"world_vector": f32(3), "gripper_closedness_action": f32(1), "terminate_episode": i32(3)},
    },
    "berkeley_cable_routing": {
        "observation": {
            "image": IMAGE,
            "top_image": IMAGE,
            "wrist225_image": IMAGE,
            "wrist45_image": IMAGE,
            "robot_state": f32(7),
            "natural_language_instruction": TEXT,
        },
        "action": {"world_vector": f32(3), "rotation_delta": f32(3), "terminate_episode": f32()},
    },
    "roboturk": {
        "observation": {"front_rgb": IMAGE, "natural_language_instruction": TEXT},
        "action": {
            "world_vector": f32(3),
            "rotation_delta": f32(3),
            "gripper_closedness_action": f32(1),
            "terminate_episode": f32(),
        },
    },
    "viola": {
        "observation": {
            "agentview_rgb": IMAGE,
            "eye_in_hand_rgb": IMAGE,
            "joint_states": f32(7),
            "gripper_states": f32(1),
            "ee_states": f32(16),
            "natural_language_instruction": TEXT,
        },
        "action": {
            "world_vector": f32(3),
            "rotation_delta": f32(3),
            "gripper_closedness_action": f32(),
            "terminate_episode": f32(),
        },
    },
    "berkeley_autolab_ur5": {
        "observation": {
            "image": IMAGE,
            "hand_image": IMAGE,
            "image_with_depth": f32(48, 64, 1),
            "robot_state": f32(15),
            "natural_language_instruction": TEXT,
        },
        "action": {
            "world_vector": f32(3),
            "rotation_delta": f32(3),
            "gripper_closedness_action": f32(),
            "terminate_episode": f32(),
        },
    },
    "toto": {
        "observation": {"image": IMAGE, "state": f32(7), "natural_language_instruction": TEXT},
        "action": {"world_vector": f32(3), "rotation_delta": f32(3), "open_gripper": BOOL, "terminate_episode": f32()},
    },
    "language_table": {
        "observation": {
            "rgb": IMAGE,
            "effector_translation": f32(2),
            "effector_target_translation": f32(2),
            "instruction": CODEPOINTS,
        },
        "action": f32(2),
    },
    "stanford_hydra_dataset_converted_externally_to_rlds": {
        "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(27)},
        "action": f32(7),
        "is_dense": BOOL,
        "language_instruction": TEXT,
        "episode_metadata": {"file_path": TEXT},
    },
    "austin_buds_dataset_converted_externally_to_rlds": {
        "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(24)},
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "nyu_franka_play_dataset_converted_externally_to_rlds": {
        "observation": {
            "image": IMAGE,
            "image_additional_view": IMAGE,
            "depth": i32(16, 16, 1),
            "depth_additional_view": i32(16, 16, 1),
            "state": f32(13),
        },
        "action": f32(15),
        "language_instruction": TEXT,
    },
    "furniture_bench_dataset_converted_externally_to_rlds": {
        "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(35)},
        "action": f32(8),
        "language_instruction": TEXT,
    },
    "ucsd_kitchen_dataset_converted_externally_to_rlds": {
        "observation": {"image": IMAGE, "state": f32(21)},
        "action": f32(8),
        "language_instruction": TEXT,
    },
    "austin_sailor_dataset_converted_externally_to_rlds": {
        "observation": {
            "image": IMAGE,
            "wrist_image": IMAGE,
            "state": f32(8),
            "state_ee": f32(16),
            "state_joint": f32(7),
            "state_gripper": f32(1),
        },
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "austin_sirius_dataset_converted_externally_to_rlds": {
        "observation": {
            "image": IMAGE,
            "wrist_image": IMAGE,
            "state": f32(8),
            "state_ee": f32(16),
            "state_joint": f32(7),
            "state_gripper": f32(1),
        },
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "dlr_edan_shared_control_converted_externally_to_rlds": {
        "observation": {"image": IMAGE, "state": f32(7)},
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "iamlab_cmu_pickup_insert_converted_externally_to_rlds": {
        "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(20)},
        "action": f32(8),
        "language_instruction": TEXT,
    },
    "utaustin_mutex": {
        "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(24)},
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "berkeley_fanuc_manipulation": {
        "observation": {"image": IMAGE, "wrist_image": IMAGE, "state": f32(13), "end_effector_state": f32(7)},
        "action": f32(6),
        "language_instruction": TEXT,
    },
    "cmu_stretch": {
        "observation": {"image": IMAGE, "state": f32(4)},
        "action": f32(8),
        "language_instruction": TEXT,
    },
    "bc_z": {
        "observation": {
            "image": IMAGE,
            "present/xyz": f32(3),
            "present/axis_angle": f32(3),
            "present/sensed_close": f32(1),
            "natural_language_instruction": TEXT,
        },
        "action": {
            "future/xyz_residual": f32(30),
            "future/axis_angle_residual": f32(30),
            "future/target_close": ("int64", (10,)),
        },
    },
    "fmb_dataset": {
        "observation": {
            "image_side_1": IMAGE,
            "image_side_2": IMAGE,
            "image_wrist_1": IMAGE,
            "image_wrist_2": IMAGE,
            "image_side_1_depth": f32(16, 16),
            "image_side_2_depth": f32(16, 16),
            "image_wrist_1_depth": f32(16, 16),
            "eef_pose": f32(7),
            "state_gripper_pose": f32(),
        },
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "dobbe": {
        "observation": {"wrist_image": IMAGE, "state": f32(7)},
        "action": f32(7),
        "language_instruction": TEXT,
    },
    "droid": {
        "observation": {
            "exterior_image_1_left": IMAGE,
            "exterior_image_2_left": IMAGE,
            "wrist_image_left": IMAGE,
            "cartesian_position": f32(6),
            "gripper_position": f32(1),
            "joint_position": f32(7),
        },
        "action": f32(7),
        "action_dict": {
            "cartesian_position": f32(6),
            "cartesian_velocity": f32(6),
            "gripper_position": f32(1),
            "gripper_velocity": f32(1),
            "joint_position": f32(7),
            "joint_velocity": f32(7),
        },
        "language_instruction": TEXT,
        "language_instruction_2": TEXT,
        "language_instruction_3": TEXT,
        "episode_metadata": {"file_path": TEXT, "recording_folderpath": TEXT},
    },
    "libero_spatial_no_noops": _LIBERO,
    "libero_object_no_noops": _LIBERO,
    "libero_goal_no_noops": _LIBERO,
    "libero_10_no_noops": _LIBERO,
}

#: datasets whose transform drops the last step (actions relabeled from the next state)
SHORTENED = {"bridge_orig", "bridge_oxe"}


def _fill(spec: Any, rng: np.random.Generator, steps: int | None) -> tf.Tensor:
    lead = () if steps is None else (steps,)
    if spec == IMAGE:
        return tf.fill(lead, ENCODED_IMAGE)
    if spec == TEXT:
        return tf.fill(lead, INSTRUCTION)
    if spec == CODEPOINTS:
        codes = np.zeros((512,), np.int32)
        codes[: len(INSTRUCTION)] = [ord(c) for c in INSTRUCTION]
        return tf.constant(np.broadcast_to(codes, lead + (512,)))
    dtype, shape = spec
    if dtype == "bool":
        return tf.constant(rng.random(lead + shape) > 0.5)
    if dtype.startswith("int"):
        return tf.constant(rng.integers(0, 2, lead + shape).astype(dtype))
    return tf.constant(rng.uniform(-1.0, 1.0, lead + shape).astype(np.float32))


def make_raw(name: str, steps: int = T, seed: int = 0, **overrides: Any) -> dict[str, Any]:
    """A raw trajectory in ``name``'s layout; ``overrides`` replace features by path (``action__world_vector``)."""
    rng = np.random.default_rng(seed)

    def build(layout: Any, path: tuple[str, ...]) -> Any:
        if isinstance(layout, dict):
            return {key: build(value, (*path, key)) for key, value in layout.items()}
        if "__".join(path) in overrides:
            return tf.constant(overrides["__".join(path)])
        return _fill(layout, rng, None if path[0] == "episode_metadata" else steps)

    return build(RAW_LAYOUTS[name], ())


def run(name: str, raw: dict[str, Any] | None = None, **overrides: Any) -> dict[str, Any]:
    """Transform a raw trajectory of ``name`` and return it as numpy."""
    out = OXE_STANDARDIZATION_TRANSFORMS[name](raw if raw is not None else make_raw(name, **overrides))
    return tf.nest.map_structure(lambda x: x.numpy(), out)


def column(*values: float) -> np.ndarray:
    return np.asarray(values, np.float32)[:, None]


# === Schema checks, every registered dataset ===


def test_every_built_in_dataset_has_a_raw_layout() -> None:
    # OXE_CONFIGS is what this package registers; other tests may register their own datasets in the same process
    assert set(OXE_CONFIGS) == set(RAW_LAYOUTS) and set(RAW_LAYOUTS) <= set(OXE_DATASET_CONFIGS)


@pytest.mark.parametrize("name", sorted(RAW_LAYOUTS))
def test_transform_outputs_the_common_schema(name: str) -> None:
    config = OXE_DATASET_CONFIGS[name]
    out = run(name)
    steps = T - 1 if name in SHORTENED else T

    assert out["action"].shape == (steps, 7) and out["action"].dtype == np.float32
    assert np.isfinite(out["action"]).all()
    assert out["language_instruction"].shape == (steps,)
    assert out["language_instruction"][0].decode() == INSTRUCTION

    obs = out["observation"]
    for camera in ("image_obs_keys", "depth_obs_keys"):
        for key in filter(None, config[camera].values()):
            assert key in obs and obs[key].shape[0] == steps, f"{camera} {key!r} missing from the output"
    for key in filter(None, config["image_obs_keys"].values()):
        assert (obs[key] == ENCODED_IMAGE).all(), "transforms must pass images through untouched"
    state_keys = [key for key in config["state_obs_keys"] if key is not None]
    for key in state_keys:
        assert key in obs and obs[key].shape[0] == steps, f"state key {key!r} missing from the output"
    if config["state_encoding"] != StateEncoding.NONE:
        width = sum(obs[key].reshape(steps, -1).shape[1] for key in state_keys)
        assert width + config["state_obs_keys"].count(None) == 8, "proprio must be 8-D"


@pytest.mark.parametrize("name", sorted(RAW_LAYOUTS))
def test_transform_runs_in_a_tf_data_graph(name: str) -> None:
    """The pipeline maps transforms over ``tf.data`` (a graph where T is unknown); results must match eager mode."""
    raw = make_raw(name)
    signature = {
        key: tf.nest.map_structure(
            lambda x, per_step=key != "episode_metadata": tf.TensorSpec(
                [None, *x.shape[1:]] if per_step else x.shape, x.dtype
            ),
            value,
        )
        for key, value in raw.items()
    }
    transform = OXE_STANDARDIZATION_TRANSFORMS[name]

    def on_a_copy(traj: dict[str, Any]) -> dict[str, Any]:
        # tf.data hands every map call a fresh structure, so transforms may edit it in place
        return transform(tf.nest.map_structure(tf.identity, traj))

    graph_out = tf.function(on_a_copy, input_signature=[signature], autograph=False)(raw)
    eager_out = run(name)
    np.testing.assert_allclose(graph_out["action"].numpy(), eager_out["action"], atol=1e-6)
    assert graph_out["language_instruction"].numpy().tolist() == eager_out["language_instruction"].tolist()


# === Per-dataset conventions ===


def test_fractal_relative_gripper_becomes_absolute_and_language_moves() -> None:
    # +1 = close, -1 = open, 0 = keep; before the first "close" the gripper was open
    out = run("fractal20220817_data", action__gripper_closedness_action=column(0, 1, 0, 0, -1, 0))
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 0, 1, 1])
    raw = make_raw("fractal20220817_data")
    np.testing.assert_allclose(out["action"][:, :3], raw["action"]["world_vector"].numpy())
    np.testing.assert_allclose(out["action"][:, 3:6], raw["action"]["rotation_delta"].numpy())
    assert "natural_language_instruction" not in out["observation"]


def test_kuka_decodes_zlib_compressed_state() -> None:
    pose = np.arange(T * 7, dtype=np.float32).reshape(T, 7)
    closed = np.arange(T, dtype=np.float32)[:, None]
    raw = make_raw("kuka")
    raw["observation"]["clip_function_input/base_pose_tool_reached"] = tf.constant(
        [zlib.compress(row.tobytes()) for row in pose]
    )
    raw["observation"]["gripper_closed"] = tf.constant([zlib.compress(row.tobytes()) for row in closed])
    out = run("kuka", raw)
    np.testing.assert_array_equal(out["observation"]["clip_function_input/base_pose_tool_reached"], pose)
    np.testing.assert_array_equal(out["observation"]["gripper_closed"], closed)
    out = run("kuka", action__gripper_closedness_action=column(0, 0, 0, 0, 0, 0))
    np.testing.assert_array_equal(out["action"][:, 6], np.ones(T))  # never commanded -> open throughout


def test_bridge_orig_binarizes_gripper_and_relabels_motion_from_state() -> None:
    state = np.cumsum(np.full((T, 7), 0.1, np.float32), axis=0) * np.arange(1, 8, dtype=np.float32)
    action = np.zeros((T, 7), np.float32)
    action[:, 6] = [1.0, 0.5, 0.2, 0.0, 0.6, 1.0]  # 0.5 -> next settled (0); 0.6 -> next settled (1)
    out = run("bridge_orig", observation__state=state, action=action)
    np.testing.assert_allclose(out["action"][:, :6], np.diff(state[:, :6], axis=0), atol=1e-6)
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 0, 1])
    np.testing.assert_allclose(out["observation"]["EEF_state"], state[:-1, :6])
    np.testing.assert_allclose(out["observation"]["gripper_state"], state[:-1, 6:])
    assert out["episode_metadata"]["file_path"] == INSTRUCTION.encode()  # episode-level data is not sliced
    assert OXE_DATASET_CONFIGS["bridge_orig"]["drop_first_transition"] is True


def test_bridge_oxe_uses_open_gripper_flag() -> None:
    flags = np.array([True, True, False, False, True, True])
    out = run("bridge_oxe", action__open_gripper=flags)
    np.testing.assert_array_equal(out["action"][:, 6], flags[:-1].astype(np.float32))
    assert OXE_DATASET_CONFIGS["bridge_oxe"]["drop_first_transition"] is True


def test_taco_play_clips_gripper_and_reads_gripper_width() -> None:
    rel = np.zeros((T, 7), np.float32)
    rel[:, 6] = [1, 1, -1, -1, 1, -1]  # CALVIN: +1 = open, -1 = close
    robot_obs = np.tile(np.arange(15, dtype=np.float32), (T, 1))
    out = run("taco_play", action__rel_actions_world=rel, observation__robot_obs=robot_obs)
    np.testing.assert_array_equal(out["action"][:, 6], [1, 1, 0, 0, 1, 0])
    np.testing.assert_array_equal(out["observation"]["state_eef"][0], np.arange(6))
    np.testing.assert_array_equal(out["observation"]["state_gripper"][:, 0], np.full(T, 6.0))


def test_jaco_play_has_no_rotation_and_absolute_gripper() -> None:
    out = run("jaco_play", action__gripper_closedness_action=column(0, -1, 0, 1, 0, 0))
    np.testing.assert_array_equal(out["action"][:, 3:6], np.zeros((T, 3)))
    np.testing.assert_array_equal(out["action"][:, 6], [0, 1, 1, 0, 0, 0])  # first command "open" -> was closed


def test_berkeley_cable_routing_gripper_stays_closed() -> None:
    np.testing.assert_array_equal(run("berkeley_cable_routing")["action"][:, 6], np.zeros(T))


def test_roboturk_inverts_absolute_closedness() -> None:
    out = run("roboturk", action__gripper_closedness_action=column(0, 0, 1, 1, 0, 1))
    np.testing.assert_array_equal(out["action"][:, 6], [1, 1, 0, 0, 1, 0])


def test_viola_clips_and_inverts_scalar_gripper() -> None:
    out = run("viola", action__gripper_closedness_action=np.array([-1, -1, 1, 1, -1, 1], np.float32))
    np.testing.assert_array_equal(out["action"][:, 6], [1, 1, 0, 0, 1, 0])


def test_berkeley_autolab_ur5_relative_gripper_and_state_slice() -> None:
    robot_state = np.tile(np.arange(15, dtype=np.float32), (T, 1))
    out = run(
        "berkeley_autolab_ur5",
        action__gripper_closedness_action=np.array([0, 1, 0, -1, 0, 0], np.float32),
        observation__robot_state=robot_state,
    )
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(out["observation"]["state"][0], np.arange(6, 14))


def test_toto_open_gripper_flag() -> None:
    out = run("toto", action__open_gripper=np.array([True, False, False, True, True, False]))
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 1, 1, 0])


def test_language_table_pads_planar_action_and_decodes_instruction() -> None:
    xy = np.tile(np.array([[0.1, -0.2]], np.float32), (T, 1))
    out = run("language_table", action=xy)
    np.testing.assert_allclose(out["action"], np.tile([[0.1, -0.2, 0, 0, 0, 0, 1]], (T, 1)))
    assert "instruction" not in out["observation"]


def test_stanford_hydra_inverts_close_flag_and_builds_eef_state() -> None:
    state = np.tile(np.arange(27, dtype=np.float32), (T, 1))
    action = np.zeros((T, 7), np.float32)
    action[:, 6] = [0, 1, 1, 0, 0, 1]
    out = run("stanford_hydra_dataset_converted_externally_to_rlds", observation__state=state, action=action)
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(out["observation"]["eef_state"][0], [0, 1, 2, 7, 8, 9])
    np.testing.assert_array_equal(out["observation"]["gripper_state"][0], [24])


@pytest.mark.parametrize(
    "name",
    [
        "austin_buds_dataset_converted_externally_to_rlds",
        "austin_sailor_dataset_converted_externally_to_rlds",
        "austin_sirius_dataset_converted_externally_to_rlds",
        "utaustin_mutex",
        "libero_spatial_no_noops",
        "libero_object_no_noops",
        "libero_goal_no_noops",
        "libero_10_no_noops",
    ],
)
def test_robosuite_style_gripper_is_clipped_and_inverted(name: str) -> None:
    action = np.tile(np.arange(7, dtype=np.float32) / 10, (T, 1))
    action[:, 6] = [-1, -1, 1, 1, -0.2, 1]  # -1 = open, +1 = close
    out = run(name, action=action)
    np.testing.assert_allclose(out["action"][:, :6], action[:, :6])
    np.testing.assert_allclose(out["action"][:, 6], [1, 1, 0, 0, 1, 0])


def test_state_slices_of_buds_mutex_and_libero() -> None:
    state24 = np.tile(np.arange(24, dtype=np.float32), (T, 1))
    for name in ("austin_buds_dataset_converted_externally_to_rlds", "utaustin_mutex"):
        np.testing.assert_array_equal(run(name, observation__state=state24)["observation"]["state"][0], np.arange(8))
    state8 = np.tile(np.arange(8, dtype=np.float32), (T, 1))
    obs = run("libero_10_no_noops", observation__state=state8)["observation"]
    np.testing.assert_array_equal(obs["EEF_state"][0], np.arange(6))
    np.testing.assert_array_equal(obs["gripper_state"][0], [6, 7])


def test_libero_no_noops_data_is_stored_rotated_and_only_noop_filtered() -> None:
    # The released *_no_noops RLDS data already hold the 180-degree rotation; rotating again would flip them back.
    for suite in ("libero_spatial_no_noops", "libero_object_no_noops", "libero_goal_no_noops", "libero_10_no_noops"):
        assert OXE_DATASET_CONFIGS[suite]["rotate_images_180"] is False
        assert OXE_DATASET_CONFIGS[suite]["filter_noops"] is True


def test_nyu_franka_play_picks_eef_deltas_from_the_15d_action() -> None:
    action = np.tile(np.arange(15, dtype=np.float32), (T, 1))
    action[:, 13] = [1, -1, 1, -1, 1, -1]  # gripper: +1 = open, -1 = close
    out = run("nyu_franka_play_dataset_converted_externally_to_rlds", action=action)
    np.testing.assert_array_equal(out["action"][0, :6], np.arange(7, 13))
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 1, 0, 1, 0])


def test_furniture_bench_converts_quaternion_delta_to_euler() -> None:
    action = np.zeros((T, 8), np.float32)
    action[:, 3:7] = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]  # 90 degrees about z, xyzw
    action[:, 7] = [-1, 1, 1, -1, -1, 1]
    state = np.tile(np.arange(35, dtype=np.float32), (T, 1))
    out = run("furniture_bench_dataset_converted_externally_to_rlds", action=action, observation__state=state)
    np.testing.assert_allclose(out["action"][:, 3:6], np.tile([0, 0, np.pi / 2], (T, 1)), atol=1e-5)
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(out["observation"]["state"][0], [0, 1, 2, 3, 4, 5, 6, 34])


def test_iamlab_converts_quaternion_and_splits_state() -> None:
    action = np.zeros((T, 8), np.float32)
    action[:, 3:7] = [np.sin(np.pi / 8), 0, 0, np.cos(np.pi / 8)]  # 45 degrees about x
    action[:, 7] = 1.0
    state = np.tile(np.arange(20, dtype=np.float32), (T, 1))
    out = run("iamlab_cmu_pickup_insert_converted_externally_to_rlds", action=action, observation__state=state)
    np.testing.assert_allclose(out["action"][:, 3:6], np.tile([np.pi / 4, 0, 0], (T, 1)), atol=1e-5)
    np.testing.assert_array_equal(out["action"][:, 6], np.ones(T))
    np.testing.assert_array_equal(out["observation"]["joint_state"][0], np.arange(7))
    np.testing.assert_array_equal(out["observation"]["gripper_state"][0], [7])


def test_ucsd_kitchen_drops_terminate_dimension() -> None:
    action = np.tile(np.arange(8, dtype=np.float32), (T, 1))
    out = run("ucsd_kitchen_dataset_converted_externally_to_rlds", action=action)
    np.testing.assert_array_equal(out["action"][0], np.arange(7))
    assert out["observation"]["joint_state"].shape == (T, 7)


def test_dlr_edan_inverts_gripper() -> None:
    action = np.zeros((T, 7), np.float32)
    action[:, 6] = [1, 1, 0, 0, 1, 0]
    out = run("dlr_edan_shared_control_converted_externally_to_rlds", action=action)
    np.testing.assert_array_equal(out["action"][:, 6], [0, 0, 1, 1, 0, 1])


def test_berkeley_fanuc_takes_gripper_from_state() -> None:
    state = np.zeros((T, 13), np.float32)
    state[:, 6] = [1, 1, 0, 0, 1, 1]
    out = run("berkeley_fanuc_manipulation", observation__state=state)
    np.testing.assert_array_equal(out["action"][:, 6], [0, 0, 1, 1, 0, 0])
    assert out["observation"]["joint_state"].shape == (T, 6)


def test_cmu_stretch_pads_orientation_and_drops_terminate() -> None:
    state = np.tile(np.array([0.1, 0.2, 0.3, 0.9], np.float32), (T, 1))
    action = np.tile(np.arange(8, dtype=np.float32), (T, 1))
    out = run("cmu_stretch", observation__state=state, action=action)
    np.testing.assert_allclose(out["observation"]["eef_state"][0], [0.1, 0.2, 0.3, 0, 0, 0])
    np.testing.assert_allclose(out["observation"]["gripper_state"][0], [0.9])
    np.testing.assert_array_equal(out["action"][0], np.arange(7))


def test_bc_z_uses_the_first_future_waypoint() -> None:
    xyz = np.tile(np.arange(30, dtype=np.float32), (T, 1))
    close = np.zeros((T, 10), np.int64)
    close[:, 0] = [0, 1, 1, 0, 1, 0]
    out = run("bc_z", **{"action__future/xyz_residual": xyz, "action__future/target_close": close})
    np.testing.assert_array_equal(out["action"][0, :3], [0, 1, 2])
    np.testing.assert_array_equal(out["action"][:, 6], [1, 0, 0, 1, 0, 1])


def test_fmb_builds_proprio_and_falls_back_to_episode_language() -> None:
    out = run("fmb_dataset", observation__state_gripper_pose=np.arange(T, dtype=np.float32))
    assert out["observation"]["proprio"].shape == (T, 8)
    np.testing.assert_array_equal(out["observation"]["proprio"][:, 7], np.arange(T))
    raw = make_raw("fmb_dataset")
    del raw["language_instruction"]
    raw["episode_metadata"] = {"episode_language_instruction": tf.constant("insert the peg")}
    assert run("fmb_dataset", raw)["language_instruction"].tolist() == [b"insert the peg"] * T


def test_dobbe_splits_state() -> None:
    state = np.tile(np.arange(7, dtype=np.float32), (T, 1))
    obs = run("dobbe", observation__state=state)["observation"]
    np.testing.assert_array_equal(obs["EEF_state"][0], np.arange(6))
    np.testing.assert_array_equal(obs["gripper_state"][0], [6])


def test_droid_uses_velocity_action_inverted_gripper_and_language_fallback() -> None:
    raw = make_raw("droid", action_dict__gripper_position=column(0, 0.2, 1, 1, 0.5, 0))
    raw["language_instruction"] = tf.constant(["", "", "a", "", "b", ""])
    raw["language_instruction_2"] = tf.constant(["x", "", "y", "z", "w", ""])
    out = run("droid", raw)
    np.testing.assert_allclose(out["action"][:, :6], raw["action_dict"]["cartesian_velocity"].numpy())
    np.testing.assert_allclose(out["action"][:, 6], [1, 0.8, 0, 0, 0.5, 1])
    assert out["language_instruction"].tolist() == [b"x", INSTRUCTION.encode(), b"a", b"z", b"b", INSTRUCTION.encode()]
