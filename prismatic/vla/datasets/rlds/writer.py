"""Write episodes as a real RLDS dataset (TFRecords + ``dataset_info.json`` through tensorflow-datasets).

Used by ``scripts/make_tiny_rlds.py`` (test data), ``scripts/convert_to_rlds.py`` (a user's own episodes) and
data collectors. The result is read back like any downloaded OXE dataset: ``tfds.builder_from_directory`` /
``tfds.builder(name, data_dir=...)``.

An *episode* is ``{"steps": <nested dict of per-step arrays, leading dim T>, "episode_metadata": {...}}``
(``episode_metadata`` optional). Strings (e.g. ``language_instruction``) are a length-T list or array of ``str``.
The RLDS step fields ``is_first``, ``is_last``, ``is_terminal`` (bool) and ``reward``, ``discount`` (float32) are
added when an episode lacks them (``is_terminal`` / ``reward`` = 1 on the last step, discount 1).

The *feature spec* is a nested dict of tfds feature connectors for one step (``tfds.features.Image``,
``tfds.features.Tensor``, ``tfds.features.Text``, or a numpy dtype for a scalar); :func:`infer_step_features`
derives one from an example episode (uint8 ``[T, H, W, 3]`` arrays become PNG images).

An image feature may also be given as a length-T list of already encoded PNG / JPEG ``bytes``
(:func:`encode_png_frames`), which tfds stores as they are: a producer can then encode in its own worker processes
instead of the single writer process, where TensorFlow's encoder costs about 7 ms per 128 px frame.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Optional

import numpy as np
import tensorflow_datasets as tfds
from tensorflow_datasets.core import utils as tfds_utils
from tensorflow_datasets.core.utils import tqdm_utils

from prismatic.util.progress import progress_bar
from prismatic.vla.datasets.pipeline.tf_setup import tf  # noqa: F401  (hides GPUs before tfds touches TensorFlow)

Episode = Mapping[str, Any]
RLDS_STEP_FIELDS = ("is_first", "is_last", "is_terminal", "reward", "discount")


def encode_png_frames(frames: np.ndarray, compress_level: int = 1) -> list[bytes]:
    """uint8 frames ``[T, H, W, 3]`` -> T PNG files as ``bytes`` (lossless, so they decode to ``frames`` exactly)."""
    from PIL import Image

    out = []
    for frame in np.asarray(frames):
        buffer = io.BytesIO()
        Image.fromarray(frame).save(buffer, format="PNG", compress_level=compress_level)
        out.append(buffer.getvalue())
    return out


def _leaf_feature(value: Any, key: str, image_encoding: str) -> Any:
    arr = np.asarray(value)
    if arr.dtype.kind in "USO":
        return tfds.features.Text()
    if arr.dtype == np.uint8 and arr.ndim == 4 and arr.shape[-1] in (1, 3):
        return tfds.features.Image(shape=arr.shape[1:], encoding_format=image_encoding)
    if arr.ndim == 1:
        return arr.dtype.type
    return tfds.features.Tensor(shape=arr.shape[1:], dtype=arr.dtype.type)


def infer_step_features(episode: Episode, image_encoding: str = "png") -> dict[str, Any]:
    """A step feature spec read off one episode's arrays (see the module docstring)."""

    def walk(tree: Mapping[str, Any], prefix: str) -> dict[str, Any]:
        return {
            k: walk(v, f"{prefix}{k}/") if isinstance(v, Mapping) else _leaf_feature(v, prefix + k, image_encoding)
            for k, v in tree.items()
        }

    return walk(episode["steps"], "")


def _with_rlds_fields(spec: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(spec)
    for field in ("is_first", "is_last", "is_terminal"):
        out.setdefault(field, np.bool_)
    out.setdefault("reward", np.float32)
    out.setdefault("discount", np.float32)
    return out


def _episode_length(steps: Mapping[str, Any]) -> int:
    lengths = set()

    def walk(tree: Mapping[str, Any]) -> None:
        for v in tree.values():
            if isinstance(v, Mapping):
                walk(v)
            else:
                lengths.add(len(v))

    walk(steps)
    if len(lengths) != 1:
        raise ValueError(f"every step feature of an episode needs the same length T; got lengths {sorted(lengths)}")
    return lengths.pop()


def episode_to_example(episode: Episode, step_spec: Mapping[str, Any]) -> dict[str, Any]:
    """An episode (stacked arrays) -> the tfds example ``{"steps": [step dicts], "episode_metadata": ...}``."""
    steps = dict(episode["steps"])
    T = _episode_length(steps)
    if T == 0:
        raise ValueError("an episode needs at least one step")
    defaults = {
        "is_first": np.arange(T) == 0,
        "is_last": np.arange(T) == T - 1,
        "is_terminal": np.arange(T) == T - 1,
        "reward": (np.arange(T) == T - 1).astype(np.float32),
        "discount": np.ones(T, np.float32),
    }
    for field, value in defaults.items():
        if field in step_spec and field not in steps:
            steps[field] = value

    missing = sorted(set(step_spec) - set(steps))
    if missing:
        raise ValueError(f"episode lacks step features {missing} named in the feature spec")

    def index(tree: Mapping[str, Any], spec: Mapping[str, Any], t: int) -> dict[str, Any]:
        out = {}
        for k, sub in spec.items():
            v = tree[k]
            if isinstance(sub, Mapping):
                out[k] = index(v, sub, t)
            else:
                out[k] = str(v[t]) if isinstance(v[t], (str, np.str_)) else v[t]
        return out

    example = {"steps": [index(steps, step_spec, t) for t in range(T)]}
    if "episode_metadata" in episode:
        example["episode_metadata"] = dict(episode["episode_metadata"])
    return example


def write_rlds_dataset(
    episodes: Iterable[Episode] | Mapping[str, Iterable[Episode]],
    data_dir: str | os.PathLike,
    name: str,
    *,
    step_features: Optional[Mapping[str, Any]] = None,
    episode_metadata_features: Optional[Mapping[str, Any]] = None,
    version: str = "1.0.0",
    description: str = "",
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write ``episodes`` (one iterable = the ``train`` split, or ``{split: iterable}``) as RLDS dataset
    ``data_dir/name/version``; returns that folder.

    ``step_features`` defaults to :func:`infer_step_features` of the first episode. Raises ``FileExistsError``
    when the version folder exists and ``overwrite`` is False (tfds would silently keep the old data).

    ``progress`` shows one bar per split of the episodes written (a status line now and then when stderr is not a
    terminal: :func:`prismatic.util.progress.progress_bar`); pass False when the caller counts the episodes on a bar
    of its own. tfds's own bars (splits, examples, shuffling) are always off: they count the same episodes again.
    """
    splits: dict[str, Iterable[Episode]] = dict(episodes) if isinstance(episodes, Mapping) else {"train": episodes}
    target = Path(data_dir) / name / version
    if target.exists():
        if not overwrite:
            raise FileExistsError(f"{target} exists; pass overwrite=True (--overwrite) to replace it")
        shutil.rmtree(target)

    iterators: dict[str, Iterator[Episode]] = {k: iter(v) for k, v in splits.items()}
    if step_features is None:
        first_split = next(iter(iterators))
        try:
            first = next(iterators[first_split])
        except StopIteration:
            raise ValueError(f"split {first_split!r} has no episodes") from None
        step_features = infer_step_features(first)
        iterators[first_split] = _chain([first], iterators[first_split])
        if episode_metadata_features is None and "episode_metadata" in first:
            episode_metadata_features = {
                k: tfds.features.Text() if isinstance(v, str) else np.asarray(v).dtype.type
                for k, v in first["episode_metadata"].items()
            }
    step_spec = _with_rlds_fields(step_features)
    features: dict[str, Any] = {"steps": tfds.features.Dataset(step_spec)}
    if episode_metadata_features:
        features["episode_metadata"] = dict(episode_metadata_features)

    builder_name = name

    class _RLDSBuilder(tfds.core.GeneratorBasedBuilder, skip_registration=True):
        name = builder_name
        VERSION = tfds.core.Version(version)

        @tfds_utils.classproperty
        @classmethod
        def code_path(cls) -> None:  # no source folder (and no checksums file) for a builder made on the fly
            return None

        def _info(self) -> tfds.core.DatasetInfo:
            return tfds.core.DatasetInfo(
                builder=self, description=description, features=tfds.features.FeaturesDict(features)
            )

        def _split_generators(self, dl_manager: Any) -> dict[str, Any]:
            bars = {split: progress_bar(it, desc=f"writing {builder_name} {split}", unit="episode",
                                        disable=not progress) for split, it in iterators.items()}
            return {split: self._generate_examples(bar) for split, bar in bars.items()}

        def _generate_examples(self, episodes: Iterator[Episode]) -> Iterator[tuple[str, dict[str, Any]]]:
            count = 0
            for i, episode in enumerate(episodes):
                example = episode_to_example(episode, step_spec)
                if episode_metadata_features and "episode_metadata" not in example:
                    raise ValueError(f"episode {i} lacks episode_metadata {sorted(episode_metadata_features)}")
                if not episode_metadata_features:
                    example.pop("episode_metadata", None)
                count += 1
                yield f"{i:08d}", example
            if count == 0:
                raise ValueError("a split has no episodes; an RLDS dataset needs at least one per split")

    builder = _RLDSBuilder(data_dir=os.fspath(data_dir))
    # tfds wants a download folder; keep it out of data_dir
    with tempfile.TemporaryDirectory(prefix="rlds_writer_") as download_dir, _without_tfds_bars():
        builder.download_and_prepare(
            download_dir=download_dir,
            download_config=tfds.download.DownloadConfig(compute_stats=tfds.download.ComputeStatsMode.SKIP),
        )
    return target


@contextlib.contextmanager
def _without_tfds_bars() -> Iterator[None]:
    """tfds's progress bars off for the block, then back as they were (tfds has a setter, no getter)."""
    was = getattr(tqdm_utils, "_active", True)
    tfds.display_progress_bar(False)
    try:
        yield
    finally:
        tfds.display_progress_bar(was)


def _chain(head: list[Episode], tail: Iterator[Episode]) -> Iterator[Episode]:
    yield from head
    yield from tail
