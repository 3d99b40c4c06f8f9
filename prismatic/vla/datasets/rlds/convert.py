"""A folder of episodes -> an RLDS dataset (TFRecords through tensorflow-datasets), all checked before writing.

Command line: ``python scripts/convert_to_rlds.py --episodes DIR --out DATA_DIR --name my_dataset [--version 1.0.0]``;
in code: ``convert(DIR, DATA_DIR, "my_dataset")`` and ``registration_snippet(...)`` for the ``register_dataset`` call.

Input layout (one sub-folder per episode, processed in name order)::

    DIR/episode_000/000.png 001.png ...    frames of the main (third-person) camera, PNG or JPEG, in step order
                   /actions.npy            float [T, A] (or actions.json: a list of T lists of A numbers)
                   /instruction.txt        the language instruction (one line)
                   /state.npy              optional float [T, S] proprioceptive state (or state.json)
                   /wrist/000.png ...      optional wrist-camera frames, as many as the main frames

Every episode needs as many frames as actions, the same frame size and the same action (and state) width as the
others, finite numbers, and a non-empty instruction; anything else stops the conversion with an error naming the
file. The output has the RLDS step features ``observation/image`` (and ``observation/wrist_image``,
``observation/state`` when given), ``action`` (float32 [A]) and ``language_instruction``, plus ``is_first`` /
``is_last`` / ``is_terminal`` / ``reward`` / ``discount``. :func:`registration_snippet` gives the ``register_dataset``
call that lets the training pipeline read it (save it in a module and pass that module to the trainer).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Optional

import numpy as np
from PIL import Image

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")


class ConversionError(ValueError):
    """The input folder does not follow the documented layout."""


def _frames(folder: Path) -> list[Path]:
    frames = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES]

    def order(p: Path) -> tuple[int, str]:
        digits = re.findall(r"\d+", p.stem)
        return (int(digits[-1]) if digits else -1, p.name)

    return sorted(frames, key=order)


def _array(folder: Path, stem: str, required: bool) -> Optional[np.ndarray]:
    npy, js = folder / f"{stem}.npy", folder / f"{stem}.json"
    if npy.is_file():
        try:
            arr = np.load(npy, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - report any unreadable file the same way
            raise ConversionError(f"{npy}: cannot read ({e})") from e
        path = npy
    elif js.is_file():
        try:
            arr = np.asarray(json.loads(js.read_text()), dtype=np.float64)
        except (json.JSONDecodeError, ValueError, TypeError) as e:
            raise ConversionError(f"{js}: not a JSON list of equal-length number lists ({e})") from e
        path = js
    elif required:
        raise ConversionError(f"{folder}: no {stem}.npy or {stem}.json")
    else:
        return None
    if arr.dtype.kind not in "iuf":
        raise ConversionError(f"{path}: expected numbers, got dtype {arr.dtype}")
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] == 0:
        raise ConversionError(f"{path}: expected a [T, D] array with T >= 1, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ConversionError(f"{path}: non-finite value (NaN or inf) at step {bad}")
    return arr.astype(np.float32)


def _image_size(path: Path) -> tuple[int, int]:
    try:
        with Image.open(path) as im:  # reads the header only
            return im.size[1], im.size[0]
    except Exception as e:  # noqa: BLE001
        raise ConversionError(f"{path}: not a readable image ({e})") from e


def _load_frames(paths: list[Path]) -> np.ndarray:
    frames = []
    for p in paths:
        try:
            with Image.open(p) as im:
                frames.append(np.asarray(im.convert("RGB")))
        except Exception as e:  # noqa: BLE001
            raise ConversionError(f"{p}: not a readable image ({e})") from e
    return np.stack(frames)


def check_episode(folder: Path) -> dict[str, Any]:
    """Validate one episode folder without decoding its frames; returns its layout (shapes per feature)."""
    frames = _frames(folder)
    if not frames:
        raise ConversionError(f"{folder}: no frames ({', '.join(FRAME_SUFFIXES)} files)")
    actions = _array(folder, "actions", required=True)
    assert actions is not None
    T = actions.shape[0]
    if len(frames) != T:
        raise ConversionError(f"{folder}: {len(frames)} frames but {T} actions; they must match")
    instruction_file = folder / "instruction.txt"
    if not instruction_file.is_file():
        raise ConversionError(f"{folder}: no instruction.txt")
    if not instruction_file.read_text().strip():
        raise ConversionError(f"{instruction_file}: the instruction is empty")
    layout: dict[str, Any] = {"action": actions.shape[1:]}
    cams = {"image": frames}
    wrist_dir = folder / "wrist"
    if wrist_dir.is_dir():
        wrist = _frames(wrist_dir)
        if len(wrist) != T:
            raise ConversionError(f"{wrist_dir}: {len(wrist)} wrist frames but {T} steps")
        cams["wrist_image"] = wrist
    for key, paths in cams.items():
        sizes = {_image_size(p): p for p in paths}
        if len(sizes) > 1:
            (s0, p0), (s1, p1) = list(sizes.items())[:2]
            raise ConversionError(f"{p1}: size {s1} differs from {p0.name}'s {s0}; frames of a camera must match")
        layout[key] = next(iter(sizes))
    state = _array(folder, "state", required=False)
    if state is not None:
        if state.shape[0] != T:
            raise ConversionError(f"{folder}: {state.shape[0]} states but {T} actions")
        layout["state"] = state.shape[1:]
    return layout


def read_episode(folder: Path) -> dict[str, Any]:
    """One (checked) episode folder -> an episode dict for ``write_rlds_dataset``."""
    actions = _array(folder, "actions", required=True)
    assert actions is not None
    T = actions.shape[0]
    observation: dict[str, Any] = {"image": _load_frames(_frames(folder))}
    if (folder / "wrist").is_dir():
        observation["wrist_image"] = _load_frames(_frames(folder / "wrist"))
    state = _array(folder, "state", required=False)
    if state is not None:
        observation["state"] = state
    instruction = (folder / "instruction.txt").read_text().strip()
    return {
        "steps": {"observation": observation, "action": actions, "language_instruction": [instruction] * T},
        "episode_metadata": {"file_path": str(folder)},
    }


def episode_folders(root: Path) -> list[Path]:
    if not root.is_dir():
        raise ConversionError(f"{root} is not a folder")
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    if not folders:
        raise ConversionError(f"{root} holds no episode folders")
    return folders


def check_episodes(root: str | Path) -> tuple[list[Path], dict[str, Any]]:
    """Validate every episode (before anything is written); returns the folders and their common layout."""
    folders = episode_folders(Path(root))
    expected = check_episode(folders[0])
    for folder in folders[1:]:
        layout = check_episode(folder)
        if layout != expected:
            keys = sorted(set(expected) | set(layout))
            diff = {k: (expected.get(k), layout.get(k)) for k in keys if expected.get(k) != layout.get(k)}
            raise ConversionError(f"{folder}: layout differs from {folders[0].name}'s (first, this): {diff}")
    return folders, expected


def convert(root: str | Path, out: str | Path, name: str, version: str = "1.0.0", overwrite: bool = False) -> Path:
    """Convert ``root``'s episodes into RLDS dataset ``out/name/version``; returns that folder."""
    import tensorflow_datasets as tfds

    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    folders, layout = check_episodes(root)
    step_features: dict[str, Any] = {
        "observation": {
            k: tfds.features.Image(shape=(*layout[k], 3), encoding_format="png")
            for k in ("image", "wrist_image")
            if k in layout
        },
        "action": tfds.features.Tensor(shape=layout["action"], dtype=np.float32),
        "language_instruction": tfds.features.Text(),
    }
    if "state" in layout:
        step_features["observation"]["state"] = tfds.features.Tensor(shape=layout["state"], dtype=np.float32)
    tfds.disable_progress_bar()
    return write_rlds_dataset(
        (read_episode(f) for f in folders),
        out,
        name,
        step_features=step_features,
        episode_metadata_features={"file_path": tfds.features.Text()},
        version=version,
        description=f"converted from {root} by scripts/convert_to_rlds.py",
        overwrite=overwrite,
    )


def registration_snippet(name: str, has_wrist: bool, has_state: bool, action_dim: int) -> str:
    """The ``register_dataset`` call for a converted dataset (its layout needs no transform)."""
    wrist = '"wrist_image"' if has_wrist else "None"
    state = '["state"]' if has_state else "[]"
    return (
        "from prismatic.vla.datasets.oxe.registry import ActionEncoding, StateEncoding, register_dataset\n\n"
        f"register_dataset(\n    {name!r},\n"
        f'    {{"image_obs_keys": {{"primary": "image", "secondary": None, "wrist": {wrist}}},\n'
        f'     "state_obs_keys": {state}, "state_encoding": StateEncoding.NONE,\n'
        f'     "action_encoding": ActionEncoding.EEF_POS,  # or the encoding of your {action_dim}-D actions\n'
        f'     "action_normalization_mask": {[True] * (action_dim - 1) + [False]}}},\n'
        "    transform=lambda traj: traj,  # already in the pipeline's layout\n)\n"
    )
