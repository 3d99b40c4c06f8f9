"""Image operations shared by training-time data code and inference code, without TensorFlow.

Inference (the policy server, the Meta-World / LIBERO evaluation) must reproduce what the training pipeline did to
the frames, but must not pay for importing TensorFlow. A model trained with the augmentation of SPEC §5 (random
resized crop of area 0.9) is evaluated on the deterministic counterpart: the centre crop of area 0.9, resized back
to the input size. LIBERO frames are rotated by 180° at train and test time.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
from PIL import Image

ImageLike = TypeVar("ImageLike", np.ndarray, Image.Image)

#: Area fraction kept by the training-time random resized crop (SPEC §5) and hence by the eval-time centre crop.
DEFAULT_CROP_AREA = 0.9


def center_crop_box(height: int, width: int, crop_area: float = DEFAULT_CROP_AREA) -> tuple[int, int, int, int]:
    """Pixel box ``(left, top, right, bottom)`` of the centred crop keeping ``crop_area`` of the image.

    The crop keeps the aspect ratio (ratio 1 in normalized coordinates, as the training crop), so each side is
    scaled by ``sqrt(crop_area)``.
    """
    if not 0.0 < crop_area <= 1.0:
        raise ValueError(f"crop_area must lie in (0, 1], got {crop_area}")
    side = math.sqrt(crop_area)
    crop_h, crop_w = height * side, width * side
    top, left = (height - crop_h) / 2.0, (width - crop_w) / 2.0
    return int(round(left)), int(round(top)), int(round(left + crop_w)), int(round(top + crop_h))


def center_crop(image: ImageLike, crop_area: float = DEFAULT_CROP_AREA) -> ImageLike:
    """Centre crop keeping ``crop_area`` of the image, resized back to the input size (bilinear).

    Accepts a PIL image or a uint8 ``[H, W, C]`` array and returns the same kind.
    """
    is_array = isinstance(image, np.ndarray)
    pil = Image.fromarray(image) if is_array else image
    width, height = pil.size
    box = center_crop_box(height, width, crop_area)
    out = pil.crop(box).resize((width, height), Image.Resampling.BILINEAR)
    return np.asarray(out) if is_array else out


def rotate_180(image: ImageLike) -> ImageLike:
    """Rotate by 180° (LIBERO renders upside down; the data and the policy both see rotated frames)."""
    if isinstance(image, np.ndarray):
        return np.ascontiguousarray(image[::-1, ::-1])
    return image.transpose(Image.Transpose.ROTATE_180)
