"""The RLDS writer stores images a producer has already encoded exactly as given."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tensorflow_datasets as tfds

from prismatic.vla.datasets.rlds.writer import encode_png_frames, write_rlds_dataset


def test_pre_encoded_png_frames_decode_to_the_original_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(5, 16, 16, 3), dtype=np.uint8)
    encoded = encode_png_frames(frames)
    assert len(encoded) == 5 and all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in encoded)
    episode = {"steps": {"observation": {"image": encoded}, "action": rng.normal(size=(5, 2)).astype(np.float32),
                         "language_instruction": ["do it"] * 5}}
    step_features = {
        "observation": {"image": tfds.features.Image(shape=(16, 16, 3), encoding_format="png")},
        "action": tfds.features.Tensor(shape=(2,), dtype=np.float32),
        "language_instruction": tfds.features.Text(),
    }
    write_rlds_dataset([episode], tmp_path, "tiny_png", step_features=step_features)

    builder = tfds.builder("tiny_png", data_dir=str(tmp_path))
    (read,) = list(tfds.as_numpy(builder.as_dataset(split="train")))
    steps = list(read["steps"])
    np.testing.assert_array_equal(np.stack([s["observation"]["image"] for s in steps]), frames)
    np.testing.assert_array_equal(np.stack([s["action"] for s in steps]), episode["steps"]["action"])
