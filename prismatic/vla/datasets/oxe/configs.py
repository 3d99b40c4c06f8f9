"""Camera, state and action-encoding configs of the OXE / LIBERO datasets, registered at import.

Each config follows :data:`~prismatic.vla.datasets.oxe.registry.OXE_DATASET_CONFIGS`:

* ``image_obs_keys`` / ``depth_obs_keys``: which raw observation key is the primary (third-person), secondary
  (third-person) and wrist camera; ``None`` = the dataset has no such camera and the pipeline pads it.
* ``state_obs_keys``: observation keys (as produced by the dataset's transform) concatenated in order into the
  8-D ``proprio`` vector laid out as ``state_encoding`` says; each ``None`` stands for one zero-padding dimension.
* ``action_encoding``: every dataset here is standardized to ``ActionEncoding.EEF_POS``.

Two optional fields ask the pipeline for a per-dataset step it performs itself (transforms never touch images):

* ``drop_first_transition: True`` - drop the first step of every episode (BridgeData's first action is all zero);
* ``rotate_images_180: True`` - rotate every camera image by 180 degrees after decoding. LIBERO renders its frames
  upside down and the paper rotates them at train and test time; the released ``*_no_noops`` RLDS data were
  regenerated with that rotation (and the no-op filter) already applied, which is why the release's LIBERO evaluation
  rotates simulator frames "to match train preprocessing". So the ``*_no_noops`` configs leave this False and set
  ``filter_noops`` (idempotent on already-filtered data); a LIBERO dataset converted from the raw HDF5 demos would
  set both.
"""

from __future__ import annotations

from typing import Any

from prismatic.vla.datasets.oxe.registry import ActionEncoding, StateEncoding, register_dataset
from prismatic.vla.datasets.oxe.transforms import OXE_TRANSFORMS


def _cams(primary: str | None = None, secondary: str | None = None, wrist: str | None = None) -> dict[str, Any]:
    return {"primary": primary, "secondary": secondary, "wrist": wrist}


def _config(
    images: dict[str, Any],
    state_obs_keys: list[str | None],
    state_encoding: StateEncoding,
    depth: dict[str, Any] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """One dataset config; every dataset here has 7-D end-effector actions."""
    return {
        "image_obs_keys": images,
        "depth_obs_keys": depth or _cams(),
        "state_obs_keys": state_obs_keys,
        "state_encoding": state_encoding,
        "action_encoding": ActionEncoding.EEF_POS,
        **extra,
    }


def _libero() -> dict[str, Any]:
    return _config(
        _cams("image", wrist="wrist_image"),
        ["EEF_state", "gripper_state"],
        StateEncoding.POS_EULER,
        rotate_images_180=False,
        filter_noops=True,
    )


_NO_STATE = [None] * 8

#: registry name -> config, for every dataset of the paper's mixture (appendix A) and the LIBERO suites
OXE_CONFIGS: dict[str, dict[str, Any]] = {
    "fractal20220817_data": _config(
        _cams("image"), ["base_pose_tool_reached", "gripper_closed"], StateEncoding.POS_QUAT
    ),
    "kuka": _config(
        _cams("image"), ["clip_function_input/base_pose_tool_reached", "gripper_closed"], StateEncoding.POS_QUAT
    ),
    "bridge_orig": _config(
        _cams("image_0", "image_1"),
        ["EEF_state", None, "gripper_state"],
        StateEncoding.POS_EULER,
        drop_first_transition=True,
    ),
    "bridge_oxe": _config(
        _cams("image", "image_1"),
        ["EEF_state", None, "gripper_state"],
        StateEncoding.POS_EULER,
        drop_first_transition=True,
    ),
    "taco_play": _config(
        _cams("rgb_static", wrist="rgb_gripper"),
        ["state_eef", None, "state_gripper"],
        StateEncoding.POS_EULER,
        depth=_cams("depth_static", wrist="depth_gripper"),
    ),
    "jaco_play": _config(
        _cams("image", wrist="image_wrist"), ["state_eef", None, "state_gripper"], StateEncoding.POS_EULER
    ),
    "berkeley_cable_routing": _config(
        _cams("image", "top_image", "wrist45_image"), ["robot_state", None], StateEncoding.JOINT
    ),
    "roboturk": _config(_cams("front_rgb"), _NO_STATE, StateEncoding.NONE),
    "viola": _config(
        _cams("agentview_rgb", wrist="eye_in_hand_rgb"), ["joint_states", "gripper_states"], StateEncoding.JOINT
    ),
    "berkeley_autolab_ur5": _config(
        _cams("image", wrist="hand_image"),
        ["state"],
        StateEncoding.POS_QUAT,
        depth=_cams("image_with_depth"),
    ),
    "toto": _config(_cams("image"), ["state", None], StateEncoding.JOINT),
    "language_table": _config(_cams("rgb"), ["effector_translation"] + [None] * 6, StateEncoding.POS_EULER),
    "stanford_hydra_dataset_converted_externally_to_rlds": _config(
        _cams("image", wrist="wrist_image"), ["eef_state", None, "gripper_state"], StateEncoding.POS_EULER
    ),
    "austin_buds_dataset_converted_externally_to_rlds": _config(
        _cams("image", wrist="wrist_image"), ["state"], StateEncoding.JOINT
    ),
    "nyu_franka_play_dataset_converted_externally_to_rlds": _config(
        _cams("image", "image_additional_view"),
        ["eef_state", None, None],
        StateEncoding.POS_EULER,
        depth=_cams("depth", "depth_additional_view"),
    ),
    "furniture_bench_dataset_converted_externally_to_rlds": _config(
        _cams("image", wrist="wrist_image"), ["state"], StateEncoding.POS_QUAT
    ),
    "ucsd_kitchen_dataset_converted_externally_to_rlds": _config(
        _cams("image"), ["joint_state", None], StateEncoding.JOINT
    ),
    "austin_sailor_dataset_converted_externally_to_rlds": _config(
        _cams("image", wrist="wrist_image"), ["state"], StateEncoding.POS_QUAT
    ),
    "austin_sirius_dataset_converted_externally_to_rlds": _config(
        _cams("image", wrist="wrist_image"), ["state"], StateEncoding.POS_QUAT
    ),
    "dlr_edan_shared_control_converted_externally_to_rlds": _config(
        _cams("image"), ["state", None], StateEncoding.POS_EULER
    ),
    "iamlab_cmu_pickup_insert_converted_externally_to_rlds": _config(
        _cams("image", wrist="wrist_image"), ["joint_state", "gripper_state"], StateEncoding.JOINT
    ),
    "utaustin_mutex": _config(_cams("image", wrist="wrist_image"), ["state"], StateEncoding.JOINT),
    "berkeley_fanuc_manipulation": _config(
        _cams("image", wrist="wrist_image"), ["joint_state", None, "gripper_state"], StateEncoding.JOINT
    ),
    "cmu_stretch": _config(_cams("image"), ["eef_state", None, "gripper_state"], StateEncoding.POS_EULER),
    "bc_z": _config(
        _cams("image"),
        ["present/xyz", "present/axis_angle", None, "present/sensed_close"],
        StateEncoding.POS_EULER,
    ),
    "fmb_dataset": _config(
        _cams("image_side_1", "image_side_2", "image_wrist_1"),
        ["proprio"],  # eef_pose (xyz + quaternion) + gripper
        StateEncoding.POS_QUAT,
        depth=_cams("image_side_1_depth", "image_side_2_depth", "image_wrist_1_depth"),
    ),
    # DobbE only has a hand-held camera; OpenVLA feeds it as the primary image.
    "dobbe": _config(_cams("wrist_image"), ["EEF_state", None, "gripper_state"], StateEncoding.POS_EULER),
    "droid": _config(
        _cams("exterior_image_1_left", "exterior_image_2_left", "wrist_image_left"),
        ["EEF_state", None, "gripper_state"],
        StateEncoding.POS_EULER,
    ),
    "libero_spatial_no_noops": _libero(),
    "libero_object_no_noops": _libero(),
    "libero_goal_no_noops": _libero(),
    "libero_10_no_noops": _libero(),
}


def register_oxe_datasets() -> None:
    """Register every dataset of :data:`OXE_CONFIGS` with its transform from :data:`OXE_TRANSFORMS`."""
    missing = sorted(set(OXE_CONFIGS) ^ set(OXE_TRANSFORMS))
    if missing:
        raise RuntimeError(f"OXE configs and transforms disagree on datasets {missing}")
    for name, config in OXE_CONFIGS.items():
        register_dataset(name, config, OXE_TRANSFORMS[name])


register_oxe_datasets()
