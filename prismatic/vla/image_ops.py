"""Image operations shared by training-time data code and inference code, without TensorFlow.

Inference (the policy server, the Meta-World / LIBERO evaluation) must reproduce what the training pipeline did to
the frames, but must not pay for importing TensorFlow. A model trained with the augmentation of SPEC §5 (random
resized crop of area 0.9) is evaluated on the deterministic counterpart: the centre crop of area 0.9, resized back
to the input size with TensorFlow's sampling, reproduced in NumPy. LIBERO frames are rotated by 180° at train and test time.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from PIL import Image

ImageLike = TypeVar("ImageLike", np.ndarray, Image.Image)

#: Area fraction kept by the training-time random resized crop (SPEC §5) and hence by the eval-time centre crop.
DEFAULT_CROP_AREA = 0.9


def center_crop(image: ImageLike, crop_area: float = DEFAULT_CROP_AREA) -> ImageLike:
    """The centred box keeping ``crop_area`` of the area (each side scaled by ``sqrt(crop_area)``, in normalized
    coordinates), sampled bilinearly back to the input size exactly as ``tf.image.crop_and_resize`` does on
    ``[0, 1]`` floats, then converted back with TF's ``x * 255.5`` truncation: the pixels of the release's eval-time
    crop, and the deterministic counterpart of the training pipeline's random resized crop (TF, same sampling).

    Accepts a PIL image or a uint8 ``[H, W, C]`` array and returns the same kind.
    """
    if not 0.0 < crop_area <= 1.0:
        raise ValueError(f"crop_area must lie in (0, 1], got {crop_area}")
    is_array = isinstance(image, np.ndarray)
    array = image if is_array else np.asarray(image)
    height, width = array.shape[:2]
    f32 = np.float32
    side = np.clip(np.sqrt(f32(crop_area)), f32(0), f32(1))
    low = (f32(1) - side) / f32(2)
    high = low + side
    pixels = array.astype(f32) * f32(1.0 / 255.0)

    def coords(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # crop_and_resize's sample positions on the box [low, high], in its float32 order of operations
        scale = (high - low) * f32(n - 1) / f32(n - 1) if n > 1 else f32(0)
        pos = low * f32(n - 1) + np.arange(n, dtype=f32) * scale
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(np.ceil(pos).astype(np.int64), n - 1)
        return lo, hi, (pos - lo.astype(f32)).astype(f32)

    y0, y1, wy = coords(height)
    x0, x1, wx = coords(width)
    wx = wx[None, :, None]
    top = pixels[y0][:, x0] + (pixels[y0][:, x1] - pixels[y0][:, x0]) * wx
    bottom = pixels[y1][:, x0] + (pixels[y1][:, x1] - pixels[y1][:, x0]) * wx
    out = np.clip(top + (bottom - top) * wy[:, None, None], f32(0), f32(1)) * f32(255.5)
    cropped = np.clip(out, 0, 255).astype(np.uint8)
    return cropped if is_array else Image.fromarray(cropped)


def rotate_180(image: ImageLike) -> ImageLike:
    """Rotate by 180° (LIBERO renders upside down; the data and the policy both see rotated frames)."""
    if isinstance(image, np.ndarray):
        return np.ascontiguousarray(image[::-1, ::-1])
    return image.transpose(Image.Transpose.ROTATE_180)
