"""Small, real RLDS datasets in the raw layouts of ``bridge_orig`` and ``fractal20220817_data``.

Command line: ``python scripts/make_tiny_rlds.py --out DIR [--episodes 8] [--steps 10] [--size S] [--seed 0]``;
in code: ``write_tiny_datasets(out, episodes=, steps=, size=, seed=)``.

The data is learnable: every frame shows one coloured square on a grey table, and the instruction names the
square's colour and a target corner ("move the red square to the top left"). The action at each step is a fixed
function of what the frame shows and what the instruction says:

* translation ``dx, dy = 0.3 * (target - position)`` (the square then moves by it), ``dz`` = +0.05 for warm
  colours (red, yellow), -0.05 for cool ones (green, blue); the end-effector pose integrates the motion, so
  Bridge's relabeling of actions from state changes gives the same actions back;
* rotation ``roll, pitch = 0.2 * (position - 0.5)``, ``yaw`` = 0.05 x the corner index - 0.075;
* gripper (absolute, 1 = open, 0 = closed): closed once the square is within 0.15 of its target.

Bridge layout (``bridge_orig`` 1.0.0): ``observation/image_0..image_3`` (S x S x 3; image_0 is the scene, image_1
a mirrored view, image_2 / image_3 black as in Bridge episodes with fewer cameras), ``observation/state`` (7:
the pose x, y, z, roll, pitch, yaw and the gripper state), ``action`` (7), step-level ``language_instruction``;
the first action of every episode is all zeros, as in the real data (the pipeline drops it).

Fractal layout (``fractal20220817_data`` 0.1.0): ``observation/image`` (S x 1.25 S x 3),
``observation/base_pose_tool_reached`` (7), ``observation/gripper_closed`` (1),
``observation/natural_language_instruction``, ``observation/natural_language_embedding`` (512), and ``action`` a dict
of ``world_vector`` (3), ``rotation_delta`` (3), ``gripper_closedness_action`` (1; relative: +1 close, -1 open,
0 keep), ``terminate_episode`` (3 int32), ``base_displacement_vector`` (2), ``base_displacement_vertical_rotation``
(1). Both carry ``reward``, ``discount``, ``is_first``, ``is_last``, ``is_terminal``.

Without ``size`` (``--size``) the images have the real shapes (256 x 256 and 256 x 320).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator, Optional

import numpy as np

COLORS = {"red": (220, 40, 40), "green": (40, 190, 60), "blue": (50, 70, 220), "yellow": (230, 210, 40)}
WARM = {"red", "yellow"}
CORNERS = {"top left": (0.2, 0.2), "top right": (0.8, 0.2), "bottom left": (0.2, 0.8), "bottom right": (0.8, 0.8)}
BRIDGE_VERSION, FRACTAL_VERSION = "1.0.0", "0.1.0"
DATASET_NAMES = ("bridge_orig", "fractal20220817_data")


def render(position: np.ndarray, color: str, height: int, width: int) -> np.ndarray:
    """A grey frame with a ``color`` square centred at ``position`` (x, y in [0, 1])."""
    frame = np.full((height, width, 3), 128, np.uint8)
    frame[: height // 12] = 96  # a darker strip: the "far wall", so images are not symmetric
    half = max(1, int(0.08 * min(height, width)))
    cx, cy = int(position[0] * (width - 1)), int(position[1] * (height - 1))
    frame[max(0, cy - half) : cy + half, max(0, cx - half) : cx + half] = COLORS[color]
    return frame


def expert_action(position: np.ndarray, color: str, corner: str) -> np.ndarray:
    """The 7-D EEF action (absolute gripper) that the frame and instruction determine (module docstring)."""
    target = np.asarray(CORNERS[corner])
    dxy = 0.3 * (target - position)
    dz = 0.05 if color in WARM else -0.05
    roll, pitch = 0.2 * (position - 0.5)
    yaw = 0.05 * list(CORNERS).index(corner) - 0.075
    gripper = 0.0 if np.linalg.norm(target - position) < 0.15 else 1.0
    return np.array([dxy[0], dxy[1], dz, roll, pitch, yaw, gripper], np.float32)


def rollout(rng: np.random.Generator, steps: int, zero_first: bool = False) -> tuple[str, str, np.ndarray, np.ndarray]:
    """One episode's colour, corner, end-effector poses ``[T, 6]`` (x, y, z, roll, pitch, yaw before each step;
    x, y is the square's position) and actions ``[T, 7]``. The pose integrates the motion part of the action,
    so ``pose[t + 1] - pose[t] == action[t, :6]`` (Bridge's transform relabels actions from state changes).
    With ``zero_first`` the first action is all zeros and nothing moves (Bridge's recorded no-op)."""
    color = str(rng.choice(list(COLORS)))
    corner = str(rng.choice(list(CORNERS)))
    pose = np.concatenate([rng.uniform(0.15, 0.85, size=2), np.zeros(4)])
    poses, actions = [], []
    for t in range(steps):
        a = np.zeros(7, np.float32) if (zero_first and t == 0) else expert_action(pose[:2], color, corner)
        poses.append(pose.copy())
        actions.append(a)
        pose = pose + a[:6]
    return color, corner, np.asarray(poses, np.float32), np.asarray(actions, np.float32)


def instruction(color: str, corner: str) -> str:
    return f"move the {color} square to the {corner}"


def bridge_episodes(n: int, steps: int, size: Optional[int], seed: int) -> Iterator[dict[str, Any]]:
    """Episodes in the raw ``bridge_orig`` layout."""
    rng = np.random.default_rng(seed)
    s = size or 256
    for i in range(n):
        color, corner, pose, act = rollout(rng, steps, zero_first=True)
        frames = np.stack([render(p, color, s, s) for p in pose[:, :2]])
        gripper = np.concatenate([[1.0], act[1:, 6]])[:, None]  # gripper command, open at the no-op step
        state = np.concatenate([pose, gripper], axis=1).astype(np.float32)
        yield {
            "steps": {
                "observation": {
                    "image_0": frames,
                    "image_1": frames[:, :, ::-1].copy(),
                    "image_2": np.zeros_like(frames),
                    "image_3": np.zeros_like(frames),
                    "state": state,
                },
                "action": act.astype(np.float32),
                "language_instruction": [instruction(color, corner)] * steps,
            },
            "episode_metadata": {"file_path": f"tiny_bridge/episode_{i:04d}", "episode_id": np.int32(i)},
        }


def _relative_gripper(absolute_open: np.ndarray) -> np.ndarray:
    """Absolute gripper (1 open, 0 closed) -> RT-1's relative closedness action (+1 close, -1 open, 0 keep)."""
    previous = np.concatenate([[1.0], absolute_open[:-1]])  # episodes start open
    rel = np.zeros_like(absolute_open)
    rel[(previous > 0.5) & (absolute_open < 0.5)] = 1.0
    rel[(previous < 0.5) & (absolute_open > 0.5)] = -1.0
    return rel


def fractal_episodes(n: int, steps: int, size: Optional[int], seed: int) -> Iterator[dict[str, Any]]:
    """Episodes in the raw ``fractal20220817_data`` layout."""
    rng = np.random.default_rng(seed)
    h = size or 256
    w = int(round(h * 1.25))
    embeddings = {c: np.random.default_rng(k).standard_normal(512).astype(np.float32) for k, c in enumerate(COLORS)}
    for _ in range(n):
        color, corner, pose, act = rollout(rng, steps)
        pos = pose[:, :2]
        frames = np.stack([render(p, color, h, w) for p in pos])
        gripper_open = act[:, 6]
        terminate = np.tile(np.array([0, 1, 0], np.int32), (steps, 1))
        terminate[-1] = [1, 0, 0]
        yield {
            "steps": {
                "observation": {
                    "image": frames,
                    "base_pose_tool_reached": np.concatenate(
                        [pos, np.zeros((steps, 1)), np.tile([1.0, 0.0, 0.0, 0.0], (steps, 1))], axis=1
                    ).astype(np.float32),
                    "gripper_closed": (1.0 - gripper_open)[:, None].astype(np.float32),
                    "natural_language_instruction": [instruction(color, corner)] * steps,
                    "natural_language_embedding": np.tile(embeddings[color], (steps, 1)),
                },
                "action": {
                    "world_vector": act[:, :3].astype(np.float32),
                    "rotation_delta": act[:, 3:6].astype(np.float32),
                    "gripper_closedness_action": _relative_gripper(gripper_open)[:, None].astype(np.float32),
                    "terminate_episode": terminate,
                    "base_displacement_vector": np.zeros((steps, 2), np.float32),
                    "base_displacement_vertical_rotation": np.zeros((steps, 1), np.float32),
                },
            }
        }


def _image(shape: tuple[int, ...]) -> Any:
    import tensorflow_datasets as tfds

    return tfds.features.Image(shape=shape, encoding_format="png")


def bridge_features(size: Optional[int]) -> dict[str, Any]:
    import tensorflow_datasets as tfds

    s = size or 256
    return {
        "observation": {
            **{f"image_{k}": _image((s, s, 3)) for k in range(4)},
            "state": tfds.features.Tensor(shape=(7,), dtype=np.float32),
        },
        "action": tfds.features.Tensor(shape=(7,), dtype=np.float32),
        "language_instruction": tfds.features.Text(),
    }


def fractal_features(size: Optional[int]) -> dict[str, Any]:
    import tensorflow_datasets as tfds

    h = size or 256
    T = tfds.features.Tensor
    return {
        "observation": {
            "image": _image((h, int(round(h * 1.25)), 3)),
            "base_pose_tool_reached": T(shape=(7,), dtype=np.float32),
            "gripper_closed": T(shape=(1,), dtype=np.float32),
            "natural_language_instruction": tfds.features.Text(),
            "natural_language_embedding": T(shape=(512,), dtype=np.float32),
        },
        "action": {
            "world_vector": T(shape=(3,), dtype=np.float32),
            "rotation_delta": T(shape=(3,), dtype=np.float32),
            "gripper_closedness_action": T(shape=(1,), dtype=np.float32),
            "terminate_episode": T(shape=(3,), dtype=np.int32),
            "base_displacement_vector": T(shape=(2,), dtype=np.float32),
            "base_displacement_vertical_rotation": T(shape=(1,), dtype=np.float32),
        },
    }


def write_tiny_datasets(
    out: str | Path,
    episodes: int = 8,
    steps: int = 10,
    size: Optional[int] = None,
    seed: int = 0,
    overwrite: bool = True,
    which: tuple[str, ...] = DATASET_NAMES,
) -> dict[str, Path]:
    """Write the tiny datasets into ``out``; returns ``{name: version folder}``."""
    import tensorflow_datasets as tfds

    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    if episodes < 1 or steps < 2:
        raise ValueError(f"need at least 1 episode of at least 2 steps, got {episodes} x {steps}")
    tfds.disable_progress_bar()
    written = {}
    if "bridge_orig" in which:
        written["bridge_orig"] = write_rlds_dataset(
            bridge_episodes(episodes, steps, size, seed),
            out,
            "bridge_orig",
            step_features=bridge_features(size),
            episode_metadata_features={"file_path": tfds.features.Text(), "episode_id": np.int32},
            version=BRIDGE_VERSION,
            description="tiny synthetic data in the bridge_orig layout (scripts/make_tiny_rlds.py)",
            overwrite=overwrite,
        )
    if "fractal20220817_data" in which:
        written["fractal20220817_data"] = write_rlds_dataset(
            fractal_episodes(episodes, steps, size, seed + 1),
            out,
            "fractal20220817_data",
            step_features=fractal_features(size),
            version=FRACTAL_VERSION,
            description="tiny synthetic data in the fractal20220817_data layout (scripts/make_tiny_rlds.py)",
            overwrite=overwrite,
        )
    return written
