"""A LeRobot dataset folder's metadata (v2.0 / v2.1 / v3.0), read with pyarrow and json, validated with clear errors.

What is read, per layout (``codebase_version`` in ``meta/info.json`` decides which):

* **v3.0**: ``meta/info.json`` (``fps``, ``features``, the ``data_path`` / ``video_path`` templates with
  ``{chunk_index}`` / ``{file_index}`` / ``{video_key}``), ``meta/tasks.parquet`` (``task_index`` beside the task
  text, which pandas wrote as the index: a column ``task`` or ``__index_level_0__``), and one row per episode in
  ``meta/episodes/chunk-*/file-*.parquet``: ``episode_index``, ``tasks`` (list of strings), ``length``,
  ``data/chunk_index`` / ``data/file_index``, ``dataset_from_index`` / ``dataset_to_index`` (global frame-row indices,
  end exclusive) and, per camera, ``videos/<key>/chunk_index`` / ``file_index`` / ``from_timestamp`` /
  ``to_timestamp`` (seconds inside an MP4 that holds many episodes). The ``stats/*`` columns are not read.
* **v2.1 / v2.0**: one parquet and one MP4 per episode (``data_path`` / ``video_path`` templates with
  ``{episode_chunk}`` = ``episode_index // chunks_size`` and ``{episode_index}``), ``meta/episodes.jsonl``
  (``episode_index``, ``tasks``, ``length``) and ``meta/tasks.jsonl`` (``task_index``, ``task``); every episode's
  video starts at time 0.

Feature dtypes: ``video`` (frames in MP4 files), ``image`` (PNG / JPEG bytes in the data parquet, as a
``{bytes, path}`` struct), ``string``, and numeric ones (``float32``, ``int64``, ``bool``, ...) of any ``shape``.
Frame rows also carry ``timestamp``, ``frame_index``, ``episode_index``, ``index`` and ``task_index``.

Every problem with the folder raises :class:`LeRobotFormatError` naming the file and the fix.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

SUPPORTED_VERSIONS = ("v2.0", "v2.1", "v3.0")
INFO_PATH = "meta/info.json"
#: frame-row columns that are bookkeeping, not features to learn from
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
CAMERA_DTYPES = ("video", "image")


class LeRobotFormatError(ValueError):
    """A LeRobot dataset folder is missing a file, has an unsupported version, or disagrees with its config."""


@dataclasses.dataclass(frozen=True)
class VideoSegment:
    """Where one camera's frames of one episode are: a file (relative to the root) and a time window in it."""

    path: str
    from_timestamp: float
    to_timestamp: float


@dataclasses.dataclass(frozen=True)
class EpisodeInfo:
    """One episode: its index, length and tasks, its rows in a data file and its video segments."""

    index: int
    length: int
    tasks: tuple[str, ...]
    data_file: str  # relative to the root
    from_index: int  # global frame-row index of the first frame (end exclusive: from_index + length)
    row_offset: int  # row of the first frame inside data_file
    videos: Mapping[str, VideoSegment]


@dataclasses.dataclass(frozen=True)
class LeRobotMeta:
    """The parsed metadata of one dataset folder."""

    root: Path
    version: str
    info: Mapping[str, Any]
    tasks: Mapping[int, str]
    episodes: tuple[EpisodeInfo, ...]

    @property
    def fps(self) -> float:
        return float(self.info["fps"])

    @property
    def features(self) -> Mapping[str, Mapping[str, Any]]:
        return self.info["features"]

    @property
    def camera_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in CAMERA_DTYPES]

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    @property
    def num_frames(self) -> int:
        return sum(e.length for e in self.episodes)

    def describe(self) -> str:
        return f"LeRobot dataset {self.root} ({self.version}, {len(self.episodes)} episodes, {self.num_frames} frames)"


def _load_json(path: Path) -> Any:
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise LeRobotFormatError(f"{path}: not valid JSON ({e}); re-download or rewrite the file") from e


def _load_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise LeRobotFormatError(f"{path} is missing; a v2.x LeRobot dataset needs it (re-download the dataset)")
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if line.strip():
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise LeRobotFormatError(f"{path}, line {n}: not valid JSON ({e})") from e
    return rows


def load_info(root: str | os.PathLike) -> dict[str, Any]:
    """``meta/info.json`` of ``root``, checked for the fields the reader needs and a supported version."""
    root = Path(root)
    if not root.is_dir():
        raise LeRobotFormatError(f"LeRobot dataset folder {root} does not exist")
    path = root / INFO_PATH
    if not path.is_file():
        found = sorted(p.name for p in root.iterdir())[:12]
        raise LeRobotFormatError(
            f"{path} is missing, so {root} is not a LeRobot dataset folder (it holds {found}). Point the dataset "
            "config's lerobot_root at the folder that holds meta/info.json, or finish the download "
            "(hf download <repo_id> --repo-type dataset)"
        )
    info = _load_json(path)
    version = info.get("codebase_version")
    if version not in SUPPORTED_VERSIONS:
        raise LeRobotFormatError(
            f"{path}: codebase_version {version!r} is not supported (supported: {', '.join(SUPPORTED_VERSIONS)}). "
            "Convert the dataset with lerobot's converters (lerobot.scripts.convert_dataset_v21_to_v30 for v2.1; "
            "older versions first to v2.1), or re-export it"
        )
    missing = [k for k in ("fps", "features", "data_path") if k not in info]
    if missing:
        raise LeRobotFormatError(f"{path}: lacks {missing}; a LeRobot {version} info.json has them")
    if any(f.get("dtype") == "video" for f in info["features"].values()) and not info.get("video_path"):
        raise LeRobotFormatError(f"{path}: has video features but no video_path template")
    return info


def _read_table(path: Path, columns: Optional[Sequence[str]] = None) -> Any:
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except Exception as e:  # noqa: BLE001 - any unreadable parquet is reported the same way
        raise LeRobotFormatError(f"{path}: cannot read the parquet file ({e}); re-download it") from e


def _tasks_v3(root: Path) -> dict[int, str]:
    import pyarrow.parquet as pq

    path = root / "meta/tasks.parquet"
    if not path.is_file():
        raise LeRobotFormatError(f"{path} is missing; a v3.0 LeRobot dataset needs it (re-download the dataset)")
    table = _read_table(path)
    names = table.column_names
    text_col = next((c for c in ("task", "__index_level_0__") if c in names), None)
    if text_col is None:  # an index pandas stored under another name: its metadata says which column
        meta = pq.read_schema(path).pandas_metadata or {}
        cols = [c for c in meta.get("index_columns", []) if isinstance(c, str) and c in names]
        text_col = cols[0] if cols else None
    if text_col is None or "task_index" not in names:
        raise LeRobotFormatError(f"{path}: expected a task_index column and the task text (column 'task' or the "
                                 f"pandas index); found columns {names}")
    return {int(i): str(t) for i, t in zip(table.column("task_index").to_pylist(), table.column(text_col).to_pylist())}


def _episodes_v3(root: Path, info: Mapping[str, Any]) -> list[EpisodeInfo]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((root / "meta/episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise LeRobotFormatError(f"{root / 'meta/episodes'} holds no chunk-*/file-*.parquet; a v3.0 LeRobot dataset "
                                 "needs them (re-download the dataset)")
    video_keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    wanted = ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
              "dataset_to_index"]
    for key in video_keys:
        wanted += [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
    tables = []
    for path in files:
        names = pq.read_schema(path).names
        missing = [c for c in wanted if c not in names]
        if missing:
            raise LeRobotFormatError(f"{path}: lacks the episode columns {missing}")
        tables.append(_read_table(path, wanted))
    rows = pa.concat_tables(tables).to_pylist()
    rows.sort(key=lambda r: int(r["episode_index"]))
    data_template = info["data_path"]
    video_template = info.get("video_path")

    # The first global row index of each data file: its frames are contiguous, in episode order.
    def data_file(r: Mapping[str, Any]) -> str:
        return data_template.format(chunk_index=int(r["data/chunk_index"]), file_index=int(r["data/file_index"]))

    file_start: dict[str, int] = {}
    for r in rows:
        f = data_file(r)
        file_start[f] = min(file_start.get(f, int(r["dataset_from_index"])), int(r["dataset_from_index"]))
    episodes = []
    for r in rows:
        f = data_file(r)
        length = int(r["length"])
        start, stop = int(r["dataset_from_index"]), int(r["dataset_to_index"])
        if stop - start != length:
            raise LeRobotFormatError(f"{files[0].parent.parent}: episode {r['episode_index']} has length {length} "
                                     f"but dataset_from_index..dataset_to_index = {start}..{stop}")
        videos = {
            key: VideoSegment(
                video_template.format(video_key=key, chunk_index=int(r[f"videos/{key}/chunk_index"]),
                                      file_index=int(r[f"videos/{key}/file_index"])),
                float(r[f"videos/{key}/from_timestamp"]),
                float(r[f"videos/{key}/to_timestamp"]),
            )
            for key in video_keys
        }
        tasks = r["tasks"] if isinstance(r["tasks"], (list, tuple)) else [r["tasks"]]
        episodes.append(EpisodeInfo(int(r["episode_index"]), length, tuple(str(t) for t in tasks), f, start,
                                    start - file_start[f], videos))
    return episodes


def _episodes_v2(root: Path, info: Mapping[str, Any]) -> list[EpisodeInfo]:
    rows = sorted(_load_jsonl(root / "meta/episodes.jsonl"), key=lambda r: int(r["episode_index"]))
    chunks_size = int(info.get("chunks_size", 1000))
    video_keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    episodes, start = [], 0
    for r in rows:
        e = int(r["episode_index"])
        chunk = e // chunks_size
        length = int(r["length"])
        videos = {
            key: VideoSegment(info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=e), 0.0,
                              length / float(info["fps"]))
            for key in video_keys
        }
        tasks = r.get("tasks", [])
        tasks = tasks if isinstance(tasks, (list, tuple)) else [tasks]
        episodes.append(EpisodeInfo(e, length, tuple(str(t) for t in tasks),
                                    info["data_path"].format(episode_chunk=chunk, episode_index=e), start, 0, videos))
        start += length
    return episodes


def load_meta(root: str | os.PathLike) -> LeRobotMeta:
    """Parse ``root``'s metadata (see the module docstring); raises :class:`LeRobotFormatError` on a bad folder."""
    root = Path(root)
    info = load_info(root)
    version = info["codebase_version"]
    if version == "v3.0":
        tasks = _tasks_v3(root)
        episodes = _episodes_v3(root, info)
    else:
        tasks = {int(r["task_index"]): str(r["task"]) for r in _load_jsonl(root / "meta/tasks.jsonl")}
        episodes = _episodes_v2(root, info)
    if not episodes:
        raise LeRobotFormatError(f"{root}: the dataset lists no episodes")
    missing = sorted({e.data_file for e in episodes if not (root / e.data_file).is_file()})
    if missing:
        raise LeRobotFormatError(f"{root}: {len(missing)} data file(s) named by the episode metadata are missing, "
                                 f"e.g. {root / missing[0]} (an incomplete download?)")
    return LeRobotMeta(root, version, info, tasks, tuple(episodes))


# --------------------------------------------------------------------------------------------------------------
# Hub ids -> local folders (offline)
# --------------------------------------------------------------------------------------------------------------


def lerobot_home() -> Path:
    """Where lerobot keeps datasets: ``$HF_LEROBOT_HOME``, else ``$HF_HOME/lerobot`` (``~/.cache/huggingface``)."""
    if os.environ.get("HF_LEROBOT_HOME"):
        return Path(os.environ["HF_LEROBOT_HOME"]).expanduser()
    return Path(os.environ.get("HF_HOME", Path.home() / ".cache" / "huggingface")).expanduser() / "lerobot"


def resolve_repo_id(repo_id: str, revision: Optional[str] = None, cache_dir: Optional[str | os.PathLike] = None) -> Path:
    """The local folder of hub dataset ``repo_id``, never touching the network: ``lerobot_home()/repo_id`` when it
    holds ``meta/info.json``, else the ``huggingface_hub`` cache's snapshot (``cache_dir`` overrides its place)."""
    tried = []
    local = lerobot_home() / repo_id
    if (local / INFO_PATH).is_file():
        return local
    tried.append(str(local))
    try:
        from huggingface_hub import snapshot_download

        path = Path(snapshot_download(repo_id, repo_type="dataset", revision=revision, local_files_only=True,
                                      cache_dir=os.fspath(cache_dir) if cache_dir is not None else None))
        if (path / INFO_PATH).is_file():
            return path
        tried.append(f"{path} (no {INFO_PATH})")
    except Exception as e:  # noqa: BLE001 - not in the cache (or no huggingface_hub): say where we looked
        tried.append(f"the huggingface_hub cache{f' {cache_dir}' if cache_dir else ''} ({type(e).__name__})")
    raise LeRobotFormatError(
        f"LeRobot dataset {repo_id!r} is not on this machine (looked in: {'; '.join(tried)}). Download it first: "
        f"hf download {repo_id} --repo-type dataset{f' --revision {revision}' if revision else ''}"
    )
