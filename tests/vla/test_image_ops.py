"""The tf-free image ops used at inference: centre crop of area 0.9 and 180° rotation."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from prismatic.vla.image_ops import center_crop, rotate_180


def test_center_crop_is_tensorflows_crop_and_resize_of_the_centred_box() -> None:
    """The pixels of ``tf.image.crop_and_resize`` on the box of area 0.9 (the release's eval-time crop, and the
    deterministic counterpart of the pipeline's random resized crop), on square and non-square frames."""
    import tensorflow as tf

    rng = np.random.default_rng(1)
    for shape, area in (((224, 224, 3), 0.9), ((100, 160, 3), 0.8), ((37, 53, 3), 0.5)):
        image = rng.integers(0, 256, shape, dtype=np.uint8)
        floats = tf.image.convert_image_dtype(tf.convert_to_tensor(image), tf.float32)[None]
        side = tf.reshape(tf.clip_by_value(tf.sqrt(area), 0, 1), (1,))  # the box in float32, as TF computes it
        low = (1 - side) / 2
        box = tf.stack([low, low, low + side, low + side], axis=1)
        want = tf.image.crop_and_resize(floats, box, tf.range(1), shape[:2])[0]
        want = tf.image.convert_image_dtype(tf.clip_by_value(want, 0, 1), tf.uint8, saturate=True).numpy()
        np.testing.assert_array_equal(center_crop(image, area), want)


def test_center_crop_array_and_pil_agree_and_keep_size() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(60, 80, 3), dtype=np.uint8)
    out = center_crop(image)
    assert out.shape == image.shape and out.dtype == np.uint8
    out_pil = center_crop(Image.fromarray(image))
    assert isinstance(out_pil, Image.Image) and out_pil.size == (80, 60)
    np.testing.assert_array_equal(np.asarray(out_pil), out)


def test_center_crop_zooms_in() -> None:
    # A frame that is white only in its outer border: the 0.9 crop cuts the border away.
    image = np.zeros((100, 100, 3), np.uint8)
    image[:2] = image[-2:] = image[:, :2] = image[:, -2:] = 255
    out = center_crop(image, 0.9)
    assert out[:, :].max() < 255 and out[50, 50].sum() == 0
    np.testing.assert_array_equal(center_crop(image, 1.0), image)
    with pytest.raises(ValueError, match="crop_area"):
        center_crop(image, 0.0)


def test_rotate_180() -> None:
    image = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    np.testing.assert_array_equal(rotate_180(image), image[::-1, ::-1])
    np.testing.assert_array_equal(rotate_180(rotate_180(image)), image)
    np.testing.assert_array_equal(np.asarray(rotate_180(Image.fromarray(image))), image[::-1, ::-1])


def test_inference_imports_pull_in_no_tensorflow() -> None:
    # The top-level package's __init__ (HF registration) is stubbed out: this checks the data package alone.
    root = Path(__file__).resolve().parents[2]
    code = (
        "import sys, types\n"
        f"pkg = types.ModuleType('prismatic'); pkg.__path__ = [{str(root / 'prismatic')!r}]\n"
        "sys.modules['prismatic'] = pkg\n"
        "import prismatic.vla.image_ops, prismatic.vla.policy_settings, prismatic.vla.datasets.statistics_file, prismatic.vla.datasets\n"
        "from prismatic.vla.datasets import center_crop, normalize\n"
        "assert 'tensorflow' not in sys.modules, 'tensorflow imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(root))
