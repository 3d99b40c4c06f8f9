"""The PyTorch side of the data pipeline: an ``IterableDataset`` over the tf.data stream, the per-sample batch
transform (prompt, action tokens, labels) and the padding collator.

TensorFlow is imported only when an :class:`RLDSDataset` is built, so the transform and the collator can be used
(and tested) without it.

**Resuming the stream.** :class:`RLDSDataset` counts the samples it has handed out. ``state_dict()`` returns that
count with the settings that define the stream (mixture, seed, rank, world size, ...); after
``load_state_dict(state)`` on a dataset built with the same settings, the next iteration rebuilds the tf.data
pipeline with ``skip_samples=count`` and continues exactly where the saved run stopped: the same frames, the same
augmentation, the same order (the skip happens before decoding, so skipped frames cost a read, not a decode). The
count is exact when the ``DataLoader`` has ``num_workers=0`` (tf.data does its own parallelism; worker processes
would each hold a copy of the stream), which is how the trainer uses it.

**On another number of ranks.** The dataset also counts the samples of each dataset it handed out
(:meth:`RLDSDataset.consumed`); the trainer sums them over ranks into a
:class:`~prismatic.vla.datasets.stream_position.DataPosition`, and :meth:`RLDSDataset.redeal` restarts this
rank's stream from it on any world size (reseeded, each dataset at its epoch, the mixture's weights kept; see
:mod:`prismatic.vla.datasets.stream_position` for what is guaranteed). A re-dealt stream then resumes exactly at
its own world size, like the first one.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from PIL import Image
from torch.nn.utils.rnn import pad_sequence
from torch.utils.data import IterableDataset

from prismatic.vla.action_tokenizer import ActionTokenizer
from prismatic.vla.datasets.pipeline.config import DataConfig
from prismatic.vla.datasets.stream_position import DataPosition, Redeal, plan_redeal
from prismatic.vla.prompting import vla_prompt

_log = logging.getLogger(__name__)

IGNORE_INDEX = -100
STATE_VERSION = 1


def _to_str(x: Any) -> str:
    if isinstance(x, bytes):
        return x.decode("utf-8")
    if isinstance(x, np.ndarray):
        return _to_str(x.item())
    return str(x)


class RLDSBatchTransform:
    """One pipeline sample -> ``{pixel_values, input_ids, labels, dataset_name}`` for action prediction.

    ``input_ids = tokenizer(prompt_fn(instruction)).input_ids + [space_id] + action_ids + [eos_id]`` with
    ``space_id = tokenizer.convert_tokens_to_ids("▁")`` (ARCHITECTURE.md's contract); ``labels`` copies it with
    every position but the action tokens and EOS set to -100 (with ``predict_stop_token=False`` EOS is ignored
    too). ``pixel_values = image_transform(PIL image of the current primary frame)``; with several ``image_keys``
    (``("image_primary", "image_wrist")``) the views' transforms are stacked along channels in that order, the
    layout the model's ``num_images_in_input`` expects. With ``use_proprio`` the current step's normalized
    ``proprio`` (float32 ``[P]``) is returned too. The action ids are those of the current step and, when the
    pipeline has a future action window, the following steps, flattened.
    With ``placeholder_id`` (the parallel action heads) the action positions hold that id instead, EOS is dropped,
    and ``actions`` holds the normalized targets (flattened ``K x D``).
    """

    def __init__(
        self,
        action_tokenizer: ActionTokenizer,
        base_tokenizer: Any,
        image_transform: Callable[[Image.Image], Any],
        prompt_fn: Callable[[str], str] = vla_prompt,
        predict_stop_token: bool = True,
        image_keys: Sequence[str] = ("image_primary",),
        placeholder_id: int | None = None,
        use_proprio: bool = False,
    ) -> None:
        self.action_tokenizer = action_tokenizer
        self.base_tokenizer = base_tokenizer
        self.image_transform = image_transform
        self.prompt_fn = prompt_fn
        self.predict_stop_token = predict_stop_token
        self.image_keys = tuple(image_keys)
        self.use_proprio = use_proprio
        #: parallel action heads: the action positions hold this id (the pad id) and EOS is not predicted
        self.placeholder_id = placeholder_id
        self.space_id = int(base_tokenizer.convert_tokens_to_ids("▁"))
        unk = getattr(base_tokenizer, "unk_token_id", None)
        if unk is not None and self.space_id == unk and base_tokenizer.convert_ids_to_tokens(unk) != "▁":
            raise ValueError("the tokenizer has no '▁' token; the action target needs it (SPEC §1)")
        if base_tokenizer.eos_token_id is None:
            raise ValueError("the tokenizer has no EOS token")
        self.eos_id = int(base_tokenizer.eos_token_id)
        self._prompt_cache: dict[str, list[int]] = {}

    def prompt_ids(self, instruction: str) -> list[int]:
        """``tokenizer(prompt).input_ids``: BOS first, no EOS. Remembered per instruction (a dataset repeats a few
        instructions over thousands of frames; the tokenizer call was a twentieth of a CPU batch's making)."""
        cached = self._prompt_cache.get(instruction)
        if cached is None:
            cached = list(self.base_tokenizer(self.prompt_fn(instruction)).input_ids)
            if cached and cached[-1] == self.eos_id:
                cached = cached[:-1]
            if len(self._prompt_cache) < PROMPT_CACHE_SIZE:
                self._prompt_cache[instruction] = cached
        return list(cached)

    def __call__(self, sample: Mapping[str, Any]) -> dict[str, Any]:
        obs = sample["observation"]
        views = [np.asarray(obs[k]) for k in self.image_keys]
        # the current step is the last of the history window
        window = views[0].shape[0] if views[0].ndim == 4 else 1
        views = [v[-1] if v.ndim == 4 else v for v in views]
        action = np.asarray(sample["action"], dtype=np.float32)
        if action.ndim == 2:
            action = action[window - 1 :]
        action_ids = self.action_tokenizer.encode(action).reshape(-1).tolist()

        prompt_ids = self.prompt_ids(_to_str(sample["language_instruction"]))
        pixels = [self.image_transform(Image.fromarray(v)) for v in views]
        out: dict[str, Any] = {"pixel_values": pixels[0] if len(pixels) == 1 else torch.cat(pixels, dim=0),
                               "dataset_name": _to_str(sample["dataset_name"])}
        if self.use_proprio:
            proprio = np.asarray(obs["proprio"], dtype=np.float32)
            out["proprio"] = torch.from_numpy((proprio[-1] if proprio.ndim == 2 else proprio).copy())
        if self.placeholder_id is not None:
            # One placeholder per action element; labels carry the action ids there, ``actions`` the targets.
            input_ids = prompt_ids + [self.space_id] + [self.placeholder_id] * len(action_ids)
            labels = [IGNORE_INDEX] * (len(prompt_ids) + 1) + action_ids
            out["actions"] = torch.from_numpy(np.clip(action.reshape(-1), -1, 1))
        else:
            input_ids = prompt_ids + [self.space_id] + action_ids + [self.eos_id]
            labels = list(input_ids)
            n_supervised = len(action_ids) + 1
            labels[: len(labels) - n_supervised] = [IGNORE_INDEX] * (len(labels) - n_supervised)
            if not self.predict_stop_token:
                labels[-1] = IGNORE_INDEX
        out["input_ids"] = torch.tensor(input_ids, dtype=torch.long)
        out["labels"] = torch.tensor(labels, dtype=torch.long)
        return out


#: distinct instructions whose prompt ids a transform remembers (OXE has ~100k; beyond this they are re-tokenized)
PROMPT_CACHE_SIZE = 65_536


@dataclasses.dataclass
class PaddedCollatorForActionPrediction:
    """Pad a list of :class:`RLDSBatchTransform` outputs into a batch.

    Returns ``pixel_values`` (stacked; a dict of stacks when the transform returns dicts), ``input_ids`` (padded
    with ``pad_token_id``), ``labels`` (padded with -100), ``attention_mask`` (1 on real tokens, from the lengths,
    so a pad id that also occurs in the text does no harm) and ``dataset_names`` (list of str). Sequences longer
    than ``model_max_length`` are cut at the end (with a warning, since the cut removes action targets).
    """

    model_max_length: int
    pad_token_id: int
    padding_side: str = "right"

    def __post_init__(self) -> None:
        if self.padding_side not in ("right", "left"):
            raise ValueError(f"padding_side must be 'right' or 'left', got {self.padding_side!r}")
        self._warned = False

    def __call__(self, instances: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        if not instances:
            raise ValueError("cannot collate an empty batch")
        input_ids, labels = [], []
        for inst in instances:
            ids, lab = torch.as_tensor(inst["input_ids"]), torch.as_tensor(inst["labels"])
            if ids.shape[0] > self.model_max_length:
                if not self._warned:
                    _log.warning(
                        "truncating a %d-token sample to model_max_length=%d", ids.shape[0], self.model_max_length
                    )
                    self._warned = True
                ids, lab = ids[: self.model_max_length], lab[: self.model_max_length]
            input_ids.append(ids)
            labels.append(lab)
        lengths = torch.tensor([x.shape[0] for x in input_ids])
        if self.padding_side == "left":
            def flip(seqs: list[torch.Tensor]) -> list[torch.Tensor]:
                return [s.flip(0) for s in seqs]

            ids_b = pad_sequence(flip(input_ids), batch_first=True, padding_value=self.pad_token_id).flip(1)
            lab_b = pad_sequence(flip(labels), batch_first=True, padding_value=IGNORE_INDEX).flip(1)
            positions = torch.arange(ids_b.shape[1]).flip(0)
        else:
            ids_b = pad_sequence(input_ids, batch_first=True, padding_value=self.pad_token_id)
            lab_b = pad_sequence(labels, batch_first=True, padding_value=IGNORE_INDEX)
            positions = torch.arange(ids_b.shape[1])
        attention_mask = (positions[None, :] < lengths[:, None]).long()

        first = instances[0]["pixel_values"]
        if isinstance(first, Mapping):
            pixel_values: Any = {k: torch.stack([inst["pixel_values"][k] for inst in instances]) for k in first}
        else:
            pixel_values = torch.stack([torch.as_tensor(inst["pixel_values"]) for inst in instances])
        batch = {
            "pixel_values": pixel_values,
            "input_ids": ids_b,
            "attention_mask": attention_mask,
            "labels": lab_b,
            "dataset_names": [str(inst.get("dataset_name", "")) for inst in instances],
        }
        for key in ("actions", "proprio"):
            if key in instances[0]:
                batch[key] = torch.stack([torch.as_tensor(inst[key], dtype=torch.float32) for inst in instances])
        return batch


def _distributed_rank_and_size() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class RLDSDataset(IterableDataset):
    """An ``IterableDataset`` over :func:`~prismatic.vla.datasets.pipeline.dataset.make_interleaved_dataset`.

    The stream is one :class:`~prismatic.vla.datasets.pipeline.config.DataConfig`: pass it as ``data_mix``, or
    (the release's signature) the mixture and its settings as arguments, ``resize_resolution`` ...
    ``image_aug`` by position and the other fields by name. Yields ``batch_transform(sample)`` per frame (the raw
    numpy sample when ``batch_transform`` is None). Built statistics are in :attr:`dataset_statistics` (save them
    with :func:`prismatic.vla.datasets.statistics_file.save_dataset_statistics`); ``len()`` is the number of
    transitions in the mixture. ``rank`` / ``world_size`` default to ``torch.distributed``'s; every rank reads a
    disjoint slice of every dataset. See the module docstring for :meth:`state_dict` / :meth:`load_state_dict`.

    ``camera_views`` defaults to the primary camera only (all OpenVLA uses; the batch transform reads
    ``image_primary``). ``dataset_modules``: modules (dotted names or ``.py`` paths) to import first, so that
    they can register the user's own datasets / mixtures.
    """

    def __init__(
        self,
        data_root_dir: str | os.PathLike,
        data_mix: str | Sequence[tuple[str, float]] | DataConfig,
        batch_transform: Callable[[Mapping[str, Any]], Any] | None,
        resize_resolution: int | tuple[int, int] = (224, 224),
        shuffle_buffer_size: int = 100_000,
        train: bool = True,
        image_aug: bool = False,
        *,
        rank: int | None = None,
        world_size: int | None = None,
        dataset_statistics: Mapping[str, Any] | str | os.PathLike | None = None,
        statistics_cache_dir: str | os.PathLike | None = None,
        dataset_modules: Sequence[str] = (),
        **settings: Any,
    ) -> None:
        super().__init__()
        import prismatic.vla.datasets.oxe  # noqa: F401  (registers the built-in datasets and mixtures)
        from prismatic.vla.datasets.oxe.registry import import_dataset_module

        for module in dataset_modules:
            import_dataset_module(module)
        if isinstance(data_mix, DataConfig):
            if settings:
                raise TypeError(f"pass the settings in the DataConfig, not beside it: {sorted(settings)}")
            config = data_mix
        else:  # the release's signature: its four settings by position or name, the others by name
            config = DataConfig.from_kwargs(data_mix, resize_resolution=resize_resolution,
                                            shuffle_buffer_size=shuffle_buffer_size, train=train, image_aug=image_aug,
                                            **settings)
        if rank is None or world_size is None:
            d_rank, d_world = _distributed_rank_and_size()
            rank = d_rank if rank is None else rank
            world_size = d_world if world_size is None else world_size
        self.batch_transform = batch_transform
        self.config = config
        self.train = config.train
        self.data_root_dir = data_root_dir
        self.rank, self.world_size = int(rank), int(world_size)
        #: what a saved position is valid for: the stream's settings, rank and world size
        self._config: dict[str, Any] = {**config.stream_state(), "rank": self.rank, "world_size": self.world_size}
        from prismatic.vla.datasets.pipeline.dataset import mixture_statistics

        # Statistics now (the trainer saves them before the first step); the tf.data pipeline is built on iteration.
        self.dataset_statistics, self.sample_weights = mixture_statistics(
            config.data_mix,
            data_root_dir,
            dataset_statistics=dataset_statistics,
            statistics_cache_dir=statistics_cache_dir,
            skip_unlabeled=config.skip_unlabeled,
        )
        self.dataset_length: int = sum(int(s["num_transitions"]) for s in self.dataset_statistics.values())
        self._samples_yielded = 0
        #: samples of each dataset handed out since the stream began (or was re-dealt), on this rank
        self._consumed: dict[str, int] = dict.fromkeys(self.sample_weights, 0)
        self._redeal: Redeal | None = None

    def _build(self, skip_samples: int) -> Any:
        from prismatic.vla.datasets.pipeline.dataset import make_interleaved_dataset

        return make_interleaved_dataset(self.config, self.data_root_dir, rank=self.rank, world_size=self.world_size,
                                        skip_samples=skip_samples, redeal=self._redeal,
                                        dataset_statistics=self.dataset_statistics)

    def __iter__(self) -> Iterator[Any]:
        if not self.train:
            self._samples_yielded = 0
            self._consumed = dict.fromkeys(self._consumed, 0)
        ds = self._build(self._samples_yielded).dataset
        for sample in ds.as_numpy_iterator():
            self._samples_yielded += 1
            name = _to_str(sample["dataset_name"])
            self._consumed[name] = self._consumed.get(name, 0) + 1
            yield sample if self.batch_transform is None else self.batch_transform(sample)

    def __len__(self) -> int:
        return self.dataset_length

    @property
    def samples_yielded(self) -> int:
        """Samples handed out so far (across iterations of a training stream)."""
        return self._samples_yielded

    def consumed(self) -> dict[str, int]:
        """Samples of each dataset this rank handed out since its stream began or was re-dealt (add them over
        ranks, and to :meth:`origin`, for the job's position)."""
        return dict(self._consumed)

    def origin(self) -> DataPosition:
        """The job's position when this stream began: nothing consumed, or where it was re-dealt."""
        if self._redeal is None:
            return DataPosition(dict.fromkeys(self.sample_weights, 0), 0)
        return DataPosition(dict(self._redeal.origin), self._redeal.generation)

    def redeal(self, position: DataPosition) -> None:
        """Restart this rank's stream from the job's ``position`` (written on any number of ranks); the next
        iteration builds the re-dealt stream (:mod:`~prismatic.vla.datasets.stream_position`)."""
        if not self.train:
            raise ValueError("only a training stream is re-dealt")
        self._redeal = plan_redeal(position, self.sample_weights, self.rank, self.world_size)
        self._samples_yielded = 0
        self._consumed = dict.fromkeys(self.sample_weights, 0)

    def state_dict(self) -> dict[str, Any]:
        """The stream position plus the settings that define the stream (JSON-serializable)."""
        state = {"version": STATE_VERSION, "samples_yielded": self._samples_yielded, **self._config,
                 "consumed": dict(self._consumed)}
        if self._redeal is not None:
            state["redeal"] = self._redeal.to_json()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Continue from a saved position; the next iteration starts at sample ``state["samples_yielded"]``.

        Raises ``ValueError`` when the saved stream was defined by other settings (another seed, mixture, rank,
        ...), since skipping would then land on a different stream.
        """
        mismatched = {
            k: (state[k], v) for k, v in self._config.items() if k in state and _normalize(state[k]) != _normalize(v)
        }
        if mismatched:
            raise ValueError(
                "cannot resume the data stream: these settings differ from the saved run (saved, now): "
                + ", ".join(f"{k}={a!r} vs {b!r}" for k, (a, b) in mismatched.items())
            )
        self._samples_yielded = int(state["samples_yielded"])
        self._consumed = {**dict.fromkeys(self.sample_weights, 0), **state.get("consumed", {})}
        self._redeal = Redeal.from_json(state["redeal"]) if state.get("redeal") else None


def _normalize(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return [_normalize(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _normalize(v) for k, v in value.items()}
    return value
