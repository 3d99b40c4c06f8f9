"""The Meta-World demonstrations as a LeRobot dataset read back like the RLDS copy: same actions after the same
transform, frames within 5 grey levels (AV1 at lerobot's defaults); the collection (``collect_metaworld.py --format lerobot``) writes one."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from prismatic.eval.metaworld import lerobot_dataset
from prismatic.eval.metaworld.dataset import DATASET_NAME, write_dataset
from prismatic.eval.metaworld.env import TASK_INSTRUCTIONS
from prismatic.eval.metaworld.experts import expert_episodes
from prismatic.vla.datasets.oxe.registry import get_dataset_config

TASK = "button-press-topdown-v3"


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("metaworld_both")
    episodes = list(expert_episodes(TASK, 2, seed=0, size=64))
    write_dataset(episodes, out, size=64)
    lerobot_dataset.write_lerobot(episodes, out, video_codec="av1")  # lerobot's defaults: crf 30, yuv420p
    return out


def _standardized(name: str, data_dir: Path) -> list[dict]:
    from prismatic.vla.datasets.oxe.registry import OXE_STANDARDIZATION_TRANSFORMS
    from prismatic.vla.datasets.pipeline.formats import open_source
    from prismatic.vla.datasets.pipeline.schema import read_standardized_trajectories

    config = get_dataset_config(name)
    source = open_source(name, data_dir, config)
    split = source.select_split(True) if name != DATASET_NAME else "train"
    ds = read_standardized_trajectories(source, split, name, config, OXE_STANDARDIZATION_TRANSFORMS[name],
                                        shuffle=False, seed=0)
    return list(ds.as_numpy_iterator())


def test_lerobot_copy_reads_like_the_rlds_copy(data_dir: Path) -> None:
    cfg = get_dataset_config(lerobot_dataset.DATASET_NAME)
    assert cfg["format"] == "lerobot" and cfg["action_normalization_mask"] == [True, True, True, False]
    rlds, lero = _standardized(DATASET_NAME, data_dir), _standardized(lerobot_dataset.DATASET_NAME, data_dir)
    assert len(rlds) == len(lero) == 2
    for b in lero:  # tfds stores episodes in an order of its own: match by content
        a = next(t for t in rlds if t["action"].tobytes() == b["action"].tobytes())
        np.testing.assert_array_equal(a["observation"]["proprio"], b["observation"]["proprio"])
        assert set(b["action"][:, 3]) <= {0.0, 0.5, 1.0}  # the OpenVLA gripper, from the same transform
        assert b["language_instruction"][0].decode() == TASK_INSTRUCTIONS[TASK]
        for camera in ("image_primary", "image_wrist"):
            fa = np.stack([np.asarray(Image.open(io.BytesIO(x))) for x in a["observation"][camera]])
            fb = np.stack([np.asarray(Image.open(io.BytesIO(x))) for x in b["observation"][camera]])
            assert fa.shape == fb.shape == (len(a["action"]), 64, 64, 3)
            err = np.abs(fa.astype(int) - fb.astype(int)).mean()
            # yuv420p's chroma subsampling alone costs 2.7 grey levels on these textured 64-px frames (a lossless
            # yuv420p h264 gives 3.1); AV1 at crf 30 adds about 1.3
            assert err < 5.0, (camera, err)


def test_collection_writes_lerobot(tmp_path: Path) -> None:
    stats = lerobot_dataset.collect_lerobot(tmp_path, [TASK], 1, size=64, workers=1, video_codec="h264",
                                            version="v2.1")
    assert stats[TASK]["episodes"] == 1
    from prismatic.vla.datasets.lerobot.meta import load_meta

    meta = load_meta(tmp_path / lerobot_dataset.DATASET_NAME)
    assert meta.version == "v2.1" and meta.episodes[0].length == stats[TASK]["steps"]
    for camera in (lerobot_dataset.CAMERA, lerobot_dataset.WRIST_CAMERA):
        assert meta.features[camera]["info"]["video.codec"] == "h264"
