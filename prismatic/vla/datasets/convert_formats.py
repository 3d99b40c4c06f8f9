"""Move data between the two formats: RLDS -> LeRobot and LeRobot -> RLDS.

Command line: ``python scripts/convert_lerobot.py to-lerobot --data-dir DIR --name NAME --out ROOT`` and
``python scripts/convert_lerobot.py to-rlds --lerobot ROOT --out DIR --name NAME``; in code :func:`rlds_to_lerobot`
and :func:`lerobot_to_rlds`.

Feature names map one to one, so a round trip gives the original names back:

=====================================  ==================================================
RLDS step feature                      LeRobot feature
=====================================  ==================================================
``observation/<k>`` (an image)         ``observation.images.<k>`` (video, or PNG image)
``observation/<k>`` (tensor / text)    ``observation.<k>``
``action`` (tensor)                    ``action``;  a dict of tensors: ``action.<k>`` each
``language_instruction`` (or          the frames' task (``task_index`` into the tasks)
``instruction_key``)
``reward``, ``discount``               ``next.reward``, ``next.discount``
``is_terminal``                        ``next.done``
``is_first``, ``is_last``              (implied by the episode boundaries)
=====================================  ==================================================

Episodes keep their stored order (RLDS: the tfds files in order, without shuffling; LeRobot: episode index), split
by split, and the splits carry over (``info.json``'s ``splits`` <-> the RLDS splits). Frames stay PNG (lossless)
unless a lossy video codec is asked for: ``rlds_to_lerobot(..., video_codec=None)`` then gives a LeRobot dataset
whose training stream equals the RLDS one frame for frame.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional

import numpy as np

from prismatic.vla.datasets.lerobot.meta import CAMERA_DTYPES, INDEX_COLUMNS, LeRobotFormatError, load_meta

_NEXT = {"reward": "next.reward", "discount": "next.discount", "is_terminal": "next.done"}
_DROPPED = ("is_first", "is_last")


def _step_layout(builder: Any, instruction_key: str) -> dict[str, Any]:
    """RLDS step feature path -> (LeRobot name, kind) with kind in image / tensor / text."""
    import tensorflow_datasets as tfds

    steps = builder.info.features["steps"].feature
    layout: dict[str, tuple[str, str]] = {}

    def kind(f: Any) -> str:
        if isinstance(f, tfds.features.Image):
            return "image"
        if isinstance(f, tfds.features.Text):
            return "text"
        if isinstance(f, tfds.features.Tensor):
            return "tensor"
        raise LeRobotFormatError(f"RLDS feature of type {type(f).__name__} has no LeRobot counterpart")

    for key, f in steps.items():
        if key == "observation":
            for k, sub in f.items():
                kd = kind(sub)
                layout[f"observation/{k}"] = (f"observation.images.{k}" if kd == "image" else f"observation.{k}", kd)
        elif key == "action":
            if isinstance(f, tfds.features.FeaturesDict):
                for k, sub in f.items():
                    layout[f"action/{k}"] = (f"action.{k}", kind(sub))
            else:
                layout["action"] = ("action", kind(f))
        elif key in _DROPPED or key == instruction_key:
            continue
        elif key in _NEXT:
            layout[key] = (_NEXT[key], "tensor")
        elif not isinstance(f, tfds.features.FeaturesDict):
            layout[key] = (key, kind(f))
    return layout


def _get(tree: Mapping[str, Any], path: str) -> Any:
    for p in path.split("/"):
        tree = tree[p]
    return tree


def rlds_to_lerobot(
    data_dir: str | os.PathLike,
    name: str,
    out: str | os.PathLike,
    *,
    fps: int = 10,
    version: str = "v3.0",
    video_codec: Optional[str] = None,
    instruction_key: str = "language_instruction",
    overwrite: bool = False,
    **writer_kwargs: Any,
) -> Path:
    """RLDS dataset ``data_dir/name`` -> LeRobot dataset ``out`` (see the module docstring); returns ``out``.

    ``video_codec`` ``None`` keeps the frames as PNG ``image`` features (lossless); ``"av1"`` / ``"h264"`` encode
    videos (lossy), ``"h264-rgb"`` lossless videos. ``writer_kwargs`` go to :func:`.writer.write_lerobot_dataset`.
    """
    from prismatic.vla.datasets.lerobot.writer import write_lerobot_dataset
    from prismatic.vla.datasets.rlds.reader import load_builder, read_raw_trajectories

    builder = load_builder(name, data_dir)
    layout = _step_layout(builder, instruction_key)
    cameras = [lr for lr, kd in layout.values() if kd == "image"]
    split_names = [s for s in ("train", "val", "test") if s in builder.info.splits]
    split_names += [s for s in builder.info.splits if s not in split_names]
    counts: dict[str, int] = {}

    def episodes() -> Iterator[dict[str, Any]]:
        for split in split_names:
            counts[split] = 0
            for traj in read_raw_trajectories(builder, split, shuffle=False, seed=0).as_numpy_iterator():
                try:
                    lang = _get(traj, instruction_key)
                except KeyError:
                    raise LeRobotFormatError(f"RLDS dataset {name!r} has no step feature {instruction_key!r} for the "
                                             "task text; pass instruction_key (e.g. observation/"
                                             "natural_language_instruction)") from None
                episode: dict[str, Any] = {"tasks": [t.decode() if isinstance(t, bytes) else str(t) for t in lang]}
                for path, (lr, kd) in layout.items():
                    value = _get(traj, path)
                    if kd == "image":
                        episode[lr] = list(value)  # encoded PNG / JPEG bytes
                    elif kd == "text":
                        episode[lr] = np.asarray(value, dtype=object)
                    else:
                        episode[lr] = np.asarray(value)
                counts[split] += 1
                yield episode

    root = write_lerobot_dataset(episodes(), out, fps=fps, version=version, video_codec=video_codec,
                                 cameras=cameras, overwrite=overwrite, **writer_kwargs)
    _write_splits(root, counts)
    return root


def _write_splits(root: Path, counts: Mapping[str, int]) -> None:
    import json

    info_path = root / "meta/info.json"
    info = json.loads(info_path.read_text())
    splits, start = {}, 0
    for split, n in counts.items():
        splits["val" if split == "validation" else split] = f"{start}:{start + n}"
        start += n
    info["splits"] = splits
    info_path.write_text(json.dumps(info, indent=4))


def _rlds_name(feature: str) -> str:
    for prefix in ("observation.images.", "observation."):
        if feature.startswith(prefix):
            return feature[len(prefix):].replace(".", "_")
    return feature.replace(".", "_")


def lerobot_to_rlds(
    root: str | os.PathLike,
    out: str | os.PathLike,
    name: str,
    *,
    version: str = "1.0.0",
    overwrite: bool = False,
) -> Path:
    """LeRobot dataset folder ``root`` -> RLDS dataset ``out/name/version`` (see the module docstring)."""
    import tensorflow_datasets as tfds

    from prismatic.vla.datasets.lerobot.reader import LeRobotSource, read_episode
    from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

    meta = load_meta(root)
    features = meta.features
    cameras = meta.camera_keys
    source = LeRobotSource(name=name, meta=meta, config={}, cameras=cameras, action_keys=[])
    observation: dict[str, Any] = {}
    steps: dict[str, Any] = {}
    rename: dict[str, tuple[str, ...]] = {}
    inverse_next = {v: k for k, v in _NEXT.items()}
    for k, f in features.items():
        if k in INDEX_COLUMNS:
            continue
        dtype = f.get("dtype")
        if dtype in CAMERA_DTYPES:
            h, w = int(f["shape"][0]), int(f["shape"][1])
            if f.get("names") and list(f["names"])[:1] == ["channels"]:
                h, w = int(f["shape"][1]), int(f["shape"][2])
            spec: Any = tfds.features.Image(shape=(h, w, 3), encoding_format="png")
        elif dtype == "string":
            spec = tfds.features.Text()
        else:
            shape = tuple(int(s) for s in f.get("shape") or (1,))
            np_dtype = np.float32 if dtype == "float16" else np.dtype(dtype).type
            spec = tfds.features.Tensor(shape=() if k in inverse_next else shape, dtype=np_dtype)
        if k.startswith("observation."):
            key = _rlds_name(k)
            if key in observation:
                raise LeRobotFormatError(f"{root}: features {k!r} and another both map to observation/{key}")
            observation[key] = spec
            rename[k] = ("observation", key)
        elif k in inverse_next:
            steps[inverse_next[k]] = spec
            rename[k] = (inverse_next[k],)
        else:
            steps[_rlds_name(k)] = spec
            rename[k] = (_rlds_name(k),)
    step_features = {"observation": observation, **steps, "language_instruction": tfds.features.Text()}

    def episodes(positions: range) -> Iterator[dict[str, Any]]:
        for p in positions:
            info = meta.episodes[p]
            arrays = read_episode(source, info, image_format="png")
            out_steps: dict[str, Any] = {"observation": {}}
            for k, path in rename.items():
                value = arrays[k]
                if k in cameras:
                    value = list(value)
                elif k in inverse_next:
                    value = np.asarray(value).reshape(len(value))
                    value = value.astype(np.bool_) if path[0] == "is_terminal" else value.astype(np.float32)
                elif features[k].get("dtype") == "string":
                    value = [v.decode() if isinstance(v, bytes) else str(v) for v in value]
                (out_steps["observation"] if path[0] == "observation" else out_steps)[path[-1]] = value
            out_steps["language_instruction"] = [t.decode() for t in arrays["language_instruction"]]
            yield {"steps": out_steps}

    n = len(meta.episodes)
    splits = meta.info.get("splits") or {"train": f"0:{n}"}
    ranges = {}
    for split, text in splits.items():
        a, b = (int(x) for x in str(text).split(":"))
        ranges[split] = range(max(0, a), min(n, b))
    tfds.disable_progress_bar()
    return write_rlds_dataset({s: episodes(r) for s, r in ranges.items() if len(r)}, out, name,
                              step_features=step_features, version=version,
                              description=f"converted from the LeRobot dataset {root}", overwrite=overwrite)


def registration_snippet(name: str, root: str | os.PathLike) -> str:
    """The ``register_lerobot_dataset`` call for a LeRobot folder (cameras, state and action read off info.json)."""
    meta = load_meta(root)
    cams = meta.camera_keys
    wrist = next((c for c in cams if "wrist" in c), None)
    primary = next((c for c in cams if c != wrist), cams[0] if cams else None)
    state = [k for k in meta.features if k in ("observation.state",)]
    action = [k for k in meta.features if k == "action"] or [k for k in meta.features if k.startswith("action")]
    return (
        "from prismatic.vla.datasets.lerobot import register_lerobot_dataset\n\n"
        f"register_lerobot_dataset(\n    {name!r},\n    root={str(root)!r},\n"
        f"    cameras={{'primary': {primary!r}, 'wrist': {wrist!r}}},\n    state={state!r},\n    action={action!r},\n"
        "    # transform=...,  # a function raw trajectory -> 7-D EEF actions, when the actions need one\n)\n"
    )
