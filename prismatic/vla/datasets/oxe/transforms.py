"""Per-dataset standardization transforms: one raw RLDS trajectory -> the pipeline's common schema.

Input: a trajectory dict of tf tensors, every per-step feature of the RLDS ``steps`` stacked on time axis 0
(``traj["observation"][key]`` is ``[T, ...]``; ``traj["action"]`` is ``[T, D]`` or a dict of ``[T, d]``; a
step-level ``language_instruction`` is ``[T]``), plus ``traj["episode_metadata"]`` where the dataset has it.

Output: the same dict with

* ``action``: float32 ``[T, 7]`` in SPEC §3's ``EEF_POS`` convention - translation delta (3), rotation delta as
  roll-pitch-yaw (3), *absolute* gripper with 1 = open and 0 = closed;
* ``observation``: the raw keys, plus any state pieces the dataset's config names in ``state_obs_keys``;
* ``language_instruction``: ``[T]`` tf.string (moved out of ``observation`` where the dataset keeps it there).

Transforms never decode or modify images: images may still be encoded strings here. Each function's docstring
gives the raw layout it was written from (the dataset's published RLDS feature spec); where that spec leaves a
convention open, the Octo / OpenVLA convention is followed and the comment says so.
"""

from __future__ import annotations


from prismatic.vla.datasets.oxe.registry import StandardizationTransform, Trajectory
from prismatic.vla.datasets.oxe.transform_utils import (
    as_column,
    binarize_gripper_actions,
    clip_and_invert_gripper_actions,
    decode_zlib_floats,
    eef_action,
    invert_gripper_actions,
    language_from_observation,
    quaternion_to_euler,
    rel2abs_gripper_actions,
    relabel_from_state,
)
from prismatic.vla.datasets.pipeline.tf_setup import tf

# === Datasets of the OpenVLA mixture (paper, appendix A) ===


def fractal_transform(traj: Trajectory) -> Trajectory:
    """``fractal20220817_data`` (RT-1, Google robot).

    Raw: observation/image (256x320x3), base_pose_tool_reached (7: xyz + quaternion xyzw), gripper_closed (1),
    natural_language_instruction (string); action = {world_vector (3), rotation_delta (3),
    gripper_closedness_action (1, relative: +1 close / -1 open), terminate_episode (3), base_displacement_vector
    (2), base_displacement_vertical_rotation (1)}. The base motion is not part of the arm action.
    """
    act = traj["action"]
    gripper = rel2abs_gripper_actions(act["gripper_closedness_action"][:, 0])
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], gripper)
    return language_from_observation(traj)


def kuka_transform(traj: Trajectory) -> Trajectory:
    """``kuka`` (QT-Opt bin picking).

    Raw: same action dict as fractal (relative gripper_closedness_action); observation/image (512x640x3),
    clip_function_input/base_pose_tool_reached (7), gripper_closed (1), natural_language_instruction. Some
    re-encoded copies (Octo / OpenVLA's preprocessed release) store the two state tensors as zlib-compressed
    float32 bytes; those are decoded here so both copies give ``[T, 7]`` / ``[T, 1]`` floats.
    """
    obs, act = traj["observation"], traj["action"]
    obs["clip_function_input/base_pose_tool_reached"] = decode_zlib_floats(
        obs["clip_function_input/base_pose_tool_reached"], 7
    )
    obs["gripper_closed"] = decode_zlib_floats(obs["gripper_closed"], 1)
    gripper = rel2abs_gripper_actions(act["gripper_closedness_action"][:, 0])
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], gripper)
    return language_from_observation(traj)


def bridge_orig_transform(traj: Trajectory) -> Trajectory:
    """``bridge_orig`` (BridgeData V2 from the project website, WidowX).

    Raw: observation/image_0..image_3 (256x256x3), observation/state (7: xyz, roll-pitch-yaw, gripper),
    action (7: xyz delta, rpy delta, gripper in [0, 1] with 1 = open), step-level language_instruction.
    The gripper is binarized; the motion is relabeled from the achieved state change (drops the last step).
    The all-zero first transition is dropped by the pipeline (config ``drop_first_transition``); that commutes
    with the relabeling, so the result does not depend on the order.
    """
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = tf.concat([action[:, :6], binarize_gripper_actions(action[:, 6])[:, None]], axis=-1)
    traj = relabel_from_state(traj)
    traj["observation"]["EEF_state"] = traj["observation"]["state"][:, :6]
    traj["observation"]["gripper_state"] = traj["observation"]["state"][:, -1:]
    return traj


def bridge_oxe_transform(traj: Trajectory) -> Trajectory:
    """``bridge_oxe`` (the BridgeData copy inside Open X-Embodiment).

    Raw: observation/image, image_1, image_2, image_3, state (7), natural_language_instruction; action =
    {world_vector (3), rotation_delta (3), open_gripper (bool, True = open), terminate_episode}. Same relabeling
    and first-transition handling as ``bridge_orig``.
    """
    act = traj["action"]
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], act["open_gripper"])
    traj = relabel_from_state(language_from_observation(traj))
    traj["observation"]["EEF_state"] = traj["observation"]["state"][:, :6]
    traj["observation"]["gripper_state"] = traj["observation"]["state"][:, -1:]
    return traj


def taco_play_transform(traj: Trajectory) -> Trajectory:
    """``taco_play`` (Franka in a play kitchen, CALVIN-style).

    Raw: observation/rgb_static (150x200x3), rgb_gripper (84x84x3), depth_static, depth_gripper, robot_obs (15:
    EE position 3, EE euler 3, gripper width 1, joints 7, gripper action 1), natural_language_instruction;
    action = {actions (7, absolute), rel_actions_world (7), rel_actions_gripper (7), terminate_episode}.
    The published description says the last action dimension has -1 = open, +1 = close, but the CALVIN
    convention the data was recorded with (and Octo / OpenVLA) is +1 = open, -1 = close; clipping to [0, 1]
    follows the latter.
    """
    obs = traj["observation"]
    obs["state_eef"] = obs["robot_obs"][:, :6]
    obs["state_gripper"] = obs["robot_obs"][:, 6:7]  # gripper width, index 6 per the published spec
    rel = tf.cast(traj["action"]["rel_actions_world"], tf.float32)
    traj["action"] = eef_action(rel[:, :3], rel[:, 3:6], tf.clip_by_value(rel[:, 6], 0.0, 1.0))
    return language_from_observation(traj)


def jaco_play_transform(traj: Trajectory) -> Trajectory:
    """``jaco_play`` (Jaco 2 tabletop pick-place).

    Raw: observation/image (224x224x3), image_wrist, end_effector_cartesian_pos (7), end_effector_cartesian_
    velocity (6), joint_pos (8), natural_language_instruction; action = {world_vector (3),
    gripper_closedness_action (1, relative), terminate_episode (3)}. There is no rotation action (zeros).
    State split follows Octo: the first 6 entries are the pose, the last one the gripper.
    """
    obs, act = traj["observation"], traj["action"]
    obs["state_eef"] = obs["end_effector_cartesian_pos"][:, :6]
    obs["state_gripper"] = obs["end_effector_cartesian_pos"][:, -1:]
    gripper = rel2abs_gripper_actions(act["gripper_closedness_action"][:, 0])
    traj["action"] = eef_action(act["world_vector"], tf.zeros_like(act["world_vector"]), gripper)
    return language_from_observation(traj)


def berkeley_cable_routing_transform(traj: Trajectory) -> Trajectory:
    """``berkeley_cable_routing`` (Franka routing a cable held in the gripper).

    Raw: observation/image, top_image, wrist225_image, wrist45_image (128x128x3), robot_state (7),
    natural_language_instruction; action = {world_vector (3), rotation_delta (3), terminate_episode}.
    The gripper holds the cable throughout, so the gripper command is constant 0 (closed).
    """
    act = traj["action"]
    closed = tf.zeros_like(act["world_vector"][:, 0])
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], closed)
    return language_from_observation(traj)


def roboturk_transform(traj: Trajectory) -> Trajectory:
    """``roboturk`` (Sawyer: cloth folding, bowl stacking).

    Raw: observation/front_rgb (480x640x3), natural_language_instruction; action = {world_vector (3),
    rotation_delta (3), gripper_closedness_action (1, absolute: 1 = close), terminate_episode}.
    """
    act = traj["action"]
    gripper = clip_and_invert_gripper_actions(act["gripper_closedness_action"])
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], gripper)
    return language_from_observation(traj)


def viola_transform(traj: Trajectory) -> Trajectory:
    """``viola`` (Franka, stylized kitchen).

    Raw: observation/agentview_rgb, eye_in_hand_rgb (224x224x3), joint_states (7), gripper_states (1),
    ee_states (16, homogeneous matrix), natural_language_instruction; action = {world_vector (3), rotation_delta
    (3), gripper_closedness_action (scalar, -1 = open / +1 = close), terminate_episode}.
    """
    act = traj["action"]
    gripper = clip_and_invert_gripper_actions(act["gripper_closedness_action"])
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], gripper)
    return language_from_observation(traj)


def berkeley_autolab_ur5_transform(traj: Trajectory) -> Trajectory:
    """``berkeley_autolab_ur5`` (UR5: cloth, pick-place).

    Raw: observation/image, hand_image (480x640x3), image_with_depth (480x640x1), robot_state (15),
    natural_language_instruction; action = {world_vector (3), rotation_delta (3), gripper_closedness_action
    (scalar, relative: 1 = close, -1 = open, 0 = no change), terminate_episode}. The state keeps robot_state[6:14]
    (EE position, EE quaternion, gripper), as Octo does.
    """
    obs, act = traj["observation"], traj["action"]
    obs["state"] = obs["robot_state"][:, 6:14]
    gripper = rel2abs_gripper_actions(act["gripper_closedness_action"])
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], gripper)
    return language_from_observation(traj)


def toto_transform(traj: Trajectory) -> Trajectory:
    """``toto`` (Franka scooping / pouring).

    Raw: observation/image (480x640x3), state (7, joint angles), natural_language_instruction; action =
    {world_vector (3), rotation_delta (3), open_gripper (bool, True = open), terminate_episode}.
    """
    act = traj["action"]
    traj["action"] = eef_action(act["world_vector"], act["rotation_delta"], act["open_gripper"])
    return language_from_observation(traj)


def language_table_transform(traj: Trajectory) -> Trajectory:
    """``language_table`` (xArm pushing blocks on a table).

    Raw: observation/rgb (360x640x3), effector_translation (2), effector_target_translation (2), instruction
    (512 int32: the UTF-8 code points of the instruction, zero-padded); action (2: planar xy delta).
    z and rotation are zero; there is no gripper, so it is held "open" (1).
    """
    action = tf.cast(traj["action"], tf.float32)
    zeros = tf.zeros_like(action[:, :1])
    traj["action"] = eef_action(
        tf.concat([action, zeros], axis=-1), tf.concat([zeros, zeros, zeros], axis=-1), tf.ones_like(zeros)
    )
    encoded = tf.strings.unicode_encode(traj["observation"].pop("instruction"), output_encoding="UTF-8")
    traj["language_instruction"] = tf.strings.split(encoded, "\x00").to_tensor(default_value="")[:, 0]
    return traj


def stanford_hydra_transform(traj: Trajectory) -> Trajectory:
    """``stanford_hydra_dataset_converted_externally_to_rlds`` (Franka, long-horizon kitchen tasks).

    Raw: observation/image, wrist_image (240x320x3), state (27: EE position 3, EE quaternion 4, EE euler 3,
    joints 7, joint velocities 7, gripper 3); action (7: xyz delta, euler delta, 1 = close gripper);
    step-level language_instruction.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], invert_gripper_actions(action[:, 6]))
    obs["eef_state"] = tf.concat([obs["state"][:, :3], obs["state"][:, 7:10]], axis=-1)
    obs["gripper_state"] = obs["state"][:, -3:-2]
    return traj


def austin_buds_transform(traj: Trajectory) -> Trajectory:
    """``austin_buds_dataset_converted_externally_to_rlds`` (Franka).

    Raw: observation/image, wrist_image (128x128x3), state (24; the first 8 are 7 joints + gripper);
    action (7: EE delta 6, gripper -1 = open / +1 = close); step-level language_instruction.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], clip_and_invert_gripper_actions(action[:, 6]))
    obs["state"] = obs["state"][:, :8]
    return traj


def nyu_franka_play_transform(traj: Trajectory) -> Trajectory:
    """``nyu_franka_play_dataset_converted_externally_to_rlds`` (Franka, toy kitchens).

    Raw: observation/image, image_additional_view (128x128x3), depth, depth_additional_view (128x128x1 int32),
    state (13; the last 6 are the EE pose); action (15: 7 joint velocities, EE delta xyz 3, EE delta rpy 3,
    gripper 1 (+1 = open, -1 = close, per Octo), terminate 1); step-level language_instruction.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, 7:10], action[:, 10:13], tf.clip_by_value(action[:, 13], 0.0, 1.0))
    obs["eef_state"] = obs["state"][:, -6:]
    return traj


def furniture_bench_transform(traj: Trajectory) -> Trajectory:
    """``furniture_bench_dataset_converted_externally_to_rlds`` (Franka assembling furniture).

    Raw: observation/image, wrist_image (224x224x3), state (35: EE position 3, EE quaternion 4, EE velocities 6,
    joints 7, joint velocities 7, joint torques 7, gripper width 1); action (8: xyz delta, quaternion delta xyzw,
    gripper -1 = open / +1 = close); step-level language_instruction.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(
        action[:, :3], quaternion_to_euler(action[:, 3:7]), clip_and_invert_gripper_actions(action[:, 7])
    )
    obs["state"] = tf.concat([obs["state"][:, :7], obs["state"][:, -1:]], axis=-1)
    return traj


def ucsd_kitchen_transform(traj: Trajectory) -> Trajectory:
    """``ucsd_kitchen_dataset_converted_externally_to_rlds`` (xArm, toy kitchens).

    Raw: observation/image (480x640x3), state (21: joint angles 7, velocities 7, torques 7); action (8: EE
    position 3, EE orientation 3, gripper open/close 1, terminate 1); step-level language_instruction. The
    published spec does not say which gripper value means open; the action is kept as Octo keeps it.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], action[:, 6])
    obs["joint_state"] = obs["state"][:, :7]
    return traj


def _franka_robosuite_transform(traj: Trajectory) -> Trajectory:
    """Shared by the UT Austin Franka datasets: action (7: EE delta 6, gripper -1 = open / +1 = close)."""
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], clip_and_invert_gripper_actions(action[:, 6]))
    return traj


def austin_sailor_transform(traj: Trajectory) -> Trajectory:
    """``austin_sailor_dataset_converted_externally_to_rlds`` (Franka, kitchen tabletop).

    Raw: observation/image, wrist_image (128x128x3), state (8), state_ee (16), state_joint (7), state_gripper (1);
    action (7: EE delta 6, gripper -1 = open / +1 = close); step-level language_instruction.
    """
    return _franka_robosuite_transform(traj)


def austin_sirius_transform(traj: Trajectory) -> Trajectory:
    """``austin_sirius_dataset_converted_externally_to_rlds`` (Franka, human-in-the-loop assembly).

    Raw: observation/image, wrist_image (84x84x3), state (8), state_ee, state_joint, state_gripper; action (7:
    EE delta 6, gripper -1 = open / +1 = close); step-level language_instruction.
    """
    return _franka_robosuite_transform(traj)


def dlr_edan_shared_control_transform(traj: Trajectory) -> Trajectory:
    """``dlr_edan_shared_control_converted_externally_to_rlds`` (DLR EDAN wheelchair arm).

    Raw: observation/image (360x640x3), state (7: EE pose 6, gripper 1); action (7: EE delta 6, gripper with
    1 = close per Octo); step-level language_instruction. The gripper convention is not in the published spec;
    Octo's inversion is followed.
    """
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], invert_gripper_actions(action[:, 6]))
    return traj


def iamlab_cmu_pickup_insert_transform(traj: Trajectory) -> Trajectory:
    """``iamlab_cmu_pickup_insert_converted_externally_to_rlds`` (Franka pick and insert).

    Raw: observation/image (360x640x3), wrist_image (240x320x3), state (20: joints 7, gripper 1, EE pose ...);
    action (8: EE position 3, EE quaternion 4 (xyzw), gripper 1); step-level language_instruction. The
    quaternion is converted to roll-pitch-yaw; the spec does not state the gripper convention, so the value is
    kept as Octo keeps it.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], quaternion_to_euler(action[:, 3:7]), action[:, 7])
    obs["joint_state"] = obs["state"][:, :7]
    obs["gripper_state"] = obs["state"][:, 7:8]
    return traj


def utaustin_mutex_transform(traj: Trajectory) -> Trajectory:
    """``utaustin_mutex`` (Franka, household tasks).

    Raw: observation/image, wrist_image (128x128x3), state (24; the first 8 are joints 7 + gripper 1); action (7:
    EE delta 6, gripper -1 = open / +1 = close); step-level language_instruction.
    """
    traj["observation"]["state"] = traj["observation"]["state"][:, :8]
    return _franka_robosuite_transform(traj)


def berkeley_fanuc_transform(traj: Trajectory) -> Trajectory:
    """``berkeley_fanuc_manipulation`` (Fanuc Mate arm).

    Raw: observation/image, wrist_image (224x224x3), state (13: joints 6, gripper open status 1, joint
    velocities 6), end_effector_state (7); action (6: xyz delta, rpy delta, no gripper); step-level
    language_instruction. The gripper command is taken from the gripper state; Octo / OpenVLA invert that state
    (treating 1 as closed) although the spec calls it "open status" - their convention is kept for checkpoint
    compatibility.
    """
    obs = traj["observation"]
    obs["joint_state"] = obs["state"][:, :6]
    obs["gripper_state"] = obs["state"][:, 6:7]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], invert_gripper_actions(obs["gripper_state"]))
    return traj


def cmu_stretch_transform(traj: Trajectory) -> Trajectory:
    """``cmu_stretch`` (Hello Stretch).

    Raw: observation/image (128x128x3), state (4: EE xyz 3, gripper 1); action (8: EE delta xyz 3, rotation
    delta 3, gripper 1, terminate 1); step-level language_instruction. The state has no orientation (zeros).
    """
    obs = traj["observation"]
    xyz = obs["state"][:, :3]
    obs["eef_state"] = tf.concat([xyz, tf.zeros_like(xyz)], axis=-1)
    obs["gripper_state"] = obs["state"][:, -1:]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], action[:, 6])
    return traj


def bc_z_transform(traj: Trajectory) -> Trajectory:
    """``bc_z`` (Google robot, BC-Z; use release 0.1.0, later ones are broken per OpenVLA).

    Raw: observation/image (171x213x3), present/xyz (3), present/axis_angle (3), present/sensed_close (1),
    natural_language_instruction; action = {future/xyz_residual (30), future/axis_angle_residual (30),
    future/target_close (10, 1 = close)}: ten future waypoints, of which the first is the next action.
    """
    act = traj["action"]
    gripper = invert_gripper_actions(act["future/target_close"][:, 0])
    traj["action"] = eef_action(act["future/xyz_residual"][:, :3], act["future/axis_angle_residual"][:, :3], gripper)
    return language_from_observation(traj)


def fmb_transform(traj: Trajectory) -> Trajectory:
    """``fmb_dataset`` (Functional Manipulation Benchmark, Franka; OpenVLA's RLDS conversion).

    Raw: observation/image_side_1, image_side_2, image_wrist_1, image_wrist_2 (256x256x3, plus ``*_depth``),
    eef_pose (7: xyz + quaternion), state_gripper_pose (scalar); action (7: EE delta 6, gripper); a step-level
    language_instruction, or (in the OXE copy) only episode_metadata/episode_language_instruction, which is then
    broadcast to every step.
    """
    obs = traj["observation"]
    obs["proprio"] = tf.concat([tf.cast(obs["eef_pose"], tf.float32), as_column(obs["state_gripper_pose"])], axis=-1)
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], action[:, 6])
    if "language_instruction" not in traj:
        episode_instruction = traj["episode_metadata"]["episode_language_instruction"]
        traj["language_instruction"] = tf.fill(tf.shape(action)[:1], episode_instruction)
    return traj


def dobbe_transform(traj: Trajectory) -> Trajectory:
    """``dobbe`` (Hello Stretch with a hand-held-tool camera).

    Raw: observation/wrist_image (256x256x3), state (7: EE xyz, rpy, gripper); action (7: EE delta 6, gripper);
    step-level language_instruction. OpenVLA uses the wrist image as the primary camera here.
    """
    obs = traj["observation"]
    obs["EEF_state"] = obs["state"][:, :6]
    obs["gripper_state"] = obs["state"][:, -1:]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], action[:, 6])
    return traj


def droid_transform(traj: Trajectory) -> Trajectory:
    """``droid`` (Franka in the wild, DROID 1.0).

    Raw: observation/exterior_image_1_left, exterior_image_2_left, wrist_image_left (180x320x3),
    cartesian_position (6), gripper_position (1, 1 = closed), joint_position (7); action (7) and action_dict =
    {cartesian_position (6), cartesian_velocity (6), gripper_position (1, 1 = closed), gripper_velocity (1),
    joint_position (7), joint_velocity (7)}; step-level language_instruction, language_instruction_2 and _3.
    The action is the base-frame Cartesian velocity command; an empty first instruction falls back to _2 / _3.
    """
    obs, act = traj["observation"], traj["action_dict"]
    velocity = tf.cast(act["cartesian_velocity"], tf.float32)
    traj["action"] = eef_action(velocity[:, :3], velocity[:, 3:6], invert_gripper_actions(act["gripper_position"]))
    obs["EEF_state"] = obs["cartesian_position"]
    obs["gripper_state"] = obs["gripper_position"]
    language = traj["language_instruction"]
    for fallback in ("language_instruction_2", "language_instruction_3"):
        if fallback in traj:
            language = tf.where(tf.strings.length(language) > 0, language, traj[fallback])
    traj["language_instruction"] = language
    return traj


def libero_transform(traj: Trajectory) -> Trajectory:
    """``libero_*_no_noops`` (LIBERO simulation, OpenVLA's re-rendered RLDS without no-op steps).

    Raw: observation/image, wrist_image (256x256x3), state (8: EE position 3, EE axis-angle 3, gripper joint
    positions 2), joint_state (7); action (7: EE delta 6, gripper -1 = open / +1 = close); step-level
    language_instruction.
    """
    obs = traj["observation"]
    action = tf.cast(traj["action"], tf.float32)
    traj["action"] = eef_action(action[:, :3], action[:, 3:6], clip_and_invert_gripper_actions(action[:, 6]))
    obs["EEF_state"] = obs["state"][:, :6]
    obs["gripper_state"] = obs["state"][:, -2:]
    return traj


#: registry name -> standardization transform, for every dataset :mod:`.configs` registers
OXE_TRANSFORMS: dict[str, StandardizationTransform] = {
    "fractal20220817_data": fractal_transform,
    "kuka": kuka_transform,
    "bridge_orig": bridge_orig_transform,
    "bridge_oxe": bridge_oxe_transform,
    "taco_play": taco_play_transform,
    "jaco_play": jaco_play_transform,
    "berkeley_cable_routing": berkeley_cable_routing_transform,
    "roboturk": roboturk_transform,
    "viola": viola_transform,
    "berkeley_autolab_ur5": berkeley_autolab_ur5_transform,
    "toto": toto_transform,
    "language_table": language_table_transform,
    "stanford_hydra_dataset_converted_externally_to_rlds": stanford_hydra_transform,
    "austin_buds_dataset_converted_externally_to_rlds": austin_buds_transform,
    "nyu_franka_play_dataset_converted_externally_to_rlds": nyu_franka_play_transform,
    "furniture_bench_dataset_converted_externally_to_rlds": furniture_bench_transform,
    "ucsd_kitchen_dataset_converted_externally_to_rlds": ucsd_kitchen_transform,
    "austin_sailor_dataset_converted_externally_to_rlds": austin_sailor_transform,
    "austin_sirius_dataset_converted_externally_to_rlds": austin_sirius_transform,
    "dlr_edan_shared_control_converted_externally_to_rlds": dlr_edan_shared_control_transform,
    "iamlab_cmu_pickup_insert_converted_externally_to_rlds": iamlab_cmu_pickup_insert_transform,
    "utaustin_mutex": utaustin_mutex_transform,
    "berkeley_fanuc_manipulation": berkeley_fanuc_transform,
    "cmu_stretch": cmu_stretch_transform,
    "bc_z": bc_z_transform,
    "fmb_dataset": fmb_transform,
    "dobbe": dobbe_transform,
    "droid": droid_transform,
    "libero_spatial_no_noops": libero_transform,
    "libero_object_no_noops": libero_transform,
    "libero_goal_no_noops": libero_transform,
    "libero_10_no_noops": libero_transform,
}
