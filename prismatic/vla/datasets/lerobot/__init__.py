"""LeRobot datasets (v2.1 and v3.0: parquet frames + MP4 videos) read and written without the ``lerobot`` package.

* :mod:`.meta`: a dataset folder's metadata (``meta/info.json``, tasks, episodes), hub ids resolved offline;
* :mod:`.video`: an episode's frames decoded from a (shared) MP4 with PyAV (torchcodec optional), seeking to the
  keyframe before the episode's start, one frame in memory at a time;
* :mod:`.reader`: episodes as raw trajectories in a ``tf.data`` stream, for the same pipeline as RLDS (a dataset
  whose registry config says ``format: lerobot`` joins mixtures with RLDS ones: same standardization, filters,
  statistics cache, augmentation, chunking, interleaving, sharding and resume);
* :mod:`.statistics`: what the pipeline's statistics need of a LeRobot dataset (its fingerprint, ``meta/stats.json``);
* :mod:`.config`: :func:`register_lerobot_dataset`;
* :mod:`.writer`: write episodes as a LeRobot v2.1 / v3.0 dataset (AV1 / h264 video or PNG images);

RLDS <-> LeRobot conversion is :mod:`prismatic.vla.datasets.convert_formats` (it needs both formats).

Nothing heavy is imported until used (TensorFlow only by the reader's ``tf.data`` functions).
"""

from __future__ import annotations

from prismatic.util.lazy import lazy_exports

_EXPORTS = {
    "register_lerobot_dataset": "prismatic.vla.datasets.lerobot.config",
    "lerobot_config": "prismatic.vla.datasets.lerobot.config",
    "identity_transform": "prismatic.vla.datasets.lerobot.config",
    "LeRobotFormatError": "prismatic.vla.datasets.lerobot.meta",
    "LeRobotMeta": "prismatic.vla.datasets.lerobot.meta",
    "load_meta": "prismatic.vla.datasets.lerobot.meta",
    "resolve_repo_id": "prismatic.vla.datasets.lerobot.meta",
    "FrameTimestampError": "prismatic.vla.datasets.lerobot.video",
    "VideoCodecError": "prismatic.vla.datasets.lerobot.video",
    "decode_frames": "prismatic.vla.datasets.lerobot.video",
    "LeRobotSource": "prismatic.vla.datasets.lerobot.reader",
    "load_source": "prismatic.vla.datasets.lerobot.reader",
    "read_episode": "prismatic.vla.datasets.lerobot.reader",
    "write_lerobot_dataset": "prismatic.vla.datasets.lerobot.writer",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
