"""Frame-level tf.data operations: decode + resize camera frames, rotate, and augment (SPEC §5).

They run after the shuffle buffer, so the buffer holds encoded bytes rather than decoded pixels. Every random
choice is a *stateless* op seeded per sample (the seed travels with the frame), so a fixed pipeline seed gives the
same augmented pixels in every run, under any parallelism, and after a resume.
"""

from __future__ import annotations

import functools
import json
import math
from typing import Any, Callable, Mapping, Optional, Sequence

from prismatic.vla.datasets.pipeline.tf_setup import tf

IMAGE_KEYS = ("image_primary", "image_secondary", "image_wrist")

#: SPEC §5, applied in this order.
DEFAULT_AUGMENT_KWARGS: dict[str, Any] = {
    "random_resized_crop": {"scale": (0.9, 0.9), "ratio": (1.0, 1.0)},
    "random_brightness": 0.2,
    "random_contrast": (0.8, 1.2),
    "random_saturation": (0.8, 1.2),
    "random_hue": 0.05,
}
AUGMENT_ORDER = ("random_resized_crop", "random_brightness", "random_contrast", "random_saturation", "random_hue")


def resize_image(image: tf.Tensor, size: Sequence[int]) -> tf.Tensor:
    """uint8 ``[H, W, C]`` -> uint8 ``[h, w, C]``, lanczos3 with antialias (a no-op when the size already matches)."""
    size = (int(size[0]), int(size[1]))

    def do_resize() -> tf.Tensor:
        resized = tf.image.resize(tf.cast(image, tf.float32), size, method="lanczos3", antialias=True)
        return tf.cast(tf.clip_by_value(tf.round(resized), 0, 255), tf.uint8)

    shape = tf.shape(image)
    same = tf.logical_and(tf.equal(shape[0], size[0]), tf.equal(shape[1], size[1]))
    out = tf.cond(same, lambda: tf.identity(image), do_resize)
    return tf.ensure_shape(out, [size[0], size[1], None])


def decode_image(encoded: tf.Tensor, size: Sequence[int], rotate_180: tf.Tensor | bool = False) -> tf.Tensor:
    """One encoded frame (PNG / JPEG bytes) -> uint8 ``[h, w, 3]``; an empty string (missing camera) -> zeros."""
    size = (int(size[0]), int(size[1]))

    def decode() -> tf.Tensor:
        image = tf.io.decode_image(encoded, channels=3, expand_animations=False)
        image = tf.cond(tf.convert_to_tensor(rotate_180), lambda: tf.image.rot90(image, k=2), lambda: image)
        return resize_image(image, size)

    out = tf.cond(tf.equal(tf.strings.length(encoded), 0), lambda: tf.zeros([size[0], size[1], 3], tf.uint8), decode)
    return tf.ensure_shape(out, [size[0], size[1], 3])


@functools.lru_cache(maxsize=None)
def _frame_decoder(size: tuple[int, int]) -> Callable[[tf.Tensor, tf.Tensor], tf.Tensor]:
    """:func:`decode_image` as one traced ``tf.function`` per output size, shared by every camera and pipeline
    built in this process (tracing is a large part of a pipeline's build time)."""
    return tf.function(
        lambda encoded, rotate: decode_image(encoded, size, rotate),
        input_signature=[tf.TensorSpec([], tf.string), tf.TensorSpec([], tf.bool)],
        autograph=False,
    )


def _per_frame(fn: Callable[[tf.Tensor], tf.Tensor], frames: tf.Tensor, spec: tf.TensorSpec) -> tf.Tensor:
    """Apply ``fn`` to each entry of a history ``[W, ...]``: unrolled when W is static, else ``tf.map_fn``."""
    if frames.shape.rank and frames.shape[0] is not None:
        return tf.stack([fn(frames[i]) for i in range(frames.shape[0])])
    return tf.map_fn(fn, frames, fn_output_signature=spec)


def decode_and_resize(
    observation: Mapping[str, Any], size: Sequence[int], rotate_180: Optional[Mapping[str, Any]] = None
) -> dict[str, Any]:
    """Decode every ``image_*`` entry (``[W]`` encoded history -> uint8 ``[W, h, w, 3]``); other keys pass."""
    size = (int(size[0]), int(size[1]))
    decoder = _frame_decoder(size)
    out = dict(observation)
    rotate_180 = rotate_180 or {}
    for key in IMAGE_KEYS:
        if key not in observation:
            continue
        flag = tf.convert_to_tensor(rotate_180.get(key, False), tf.bool)
        out[key] = _per_frame(
            lambda e: decoder(e, flag), observation[key], tf.TensorSpec([size[0], size[1], 3], tf.uint8)
        )
    return out


def _seeds(seed: tf.Tensor, n: int) -> list[tf.Tensor]:
    return list(tf.unstack(tf.random.experimental.stateless_split(seed, num=n)))


def random_resized_crop(
    image: tf.Tensor, seed: tf.Tensor, scale: Sequence[float] = (0.9, 0.9), ratio: Sequence[float] = (1.0, 1.0)
) -> tf.Tensor:
    """Crop a random box of area ``scale`` and aspect ``ratio`` (in normalized coordinates), resize back to HxW.

    ``image`` is float ``[..., H, W, C]`` in [0, 1]; a leading history axis shares one box.
    """
    s_area, s_ratio, s_y, s_x = _seeds(seed, 4)
    area = tf.random.stateless_uniform([], s_area, minval=float(scale[0]), maxval=float(scale[1]))
    log_r = tf.random.stateless_uniform([], s_ratio, minval=math.log(ratio[0]), maxval=math.log(ratio[1]))
    r = tf.exp(log_r)
    h = tf.minimum(tf.sqrt(area / r), 1.0)
    w = tf.minimum(tf.sqrt(area * r), 1.0)
    y0 = tf.random.stateless_uniform([], s_y) * (1.0 - h)
    x0 = tf.random.stateless_uniform([], s_x) * (1.0 - w)
    batched = image if image.shape.rank == 4 else image[None]
    n = tf.shape(batched)[0]
    boxes = tf.tile(tf.stack([y0, x0, y0 + h, x0 + w])[None], [n, 1])
    out_size = tf.shape(batched)[1:3]
    cropped = tf.image.crop_and_resize(batched, boxes, tf.range(n), out_size, method="bilinear")
    return cropped if image.shape.rank == 4 else cropped[0]


def augment_image(
    image: tf.Tensor, seed: tf.Tensor, augment_kwargs: Optional[Mapping[str, Any]] = None
) -> tf.Tensor:
    """Apply the augmentations of ``augment_kwargs`` (default SPEC §5) in SPEC order to uint8 ``[..., H, W, 3]``.

    A key absent from ``augment_kwargs`` is skipped. ``seed`` is an int ``[2]`` tensor; the same seed always
    gives the same output.
    """
    kwargs = DEFAULT_AUGMENT_KWARGS if augment_kwargs is None else augment_kwargs
    unknown = set(kwargs) - set(AUGMENT_ORDER)
    if unknown:
        raise ValueError(f"unknown augmentations {sorted(unknown)}; known: {list(AUGMENT_ORDER)}")
    seeds = dict(zip(AUGMENT_ORDER, _seeds(tf.cast(seed, tf.int64), len(AUGMENT_ORDER))))
    x = tf.image.convert_image_dtype(image, tf.float32)
    for op in AUGMENT_ORDER:
        if op not in kwargs:
            continue
        arg, s = kwargs[op], seeds[op]
        if op == "random_resized_crop":
            x = random_resized_crop(x, s, scale=arg.get("scale", (0.9, 0.9)), ratio=arg.get("ratio", (1.0, 1.0)))
        elif op == "random_brightness":
            x = tf.image.stateless_random_brightness(x, max_delta=float(arg), seed=s)
        elif op == "random_contrast":
            x = tf.image.stateless_random_contrast(x, lower=float(arg[0]), upper=float(arg[1]), seed=s)
        elif op == "random_saturation":
            x = tf.image.stateless_random_saturation(x, lower=float(arg[0]), upper=float(arg[1]), seed=s)
        elif op == "random_hue":
            x = tf.image.stateless_random_hue(x, max_delta=float(arg), seed=s)
        x = tf.clip_by_value(x, 0.0, 1.0)
    return tf.image.convert_image_dtype(x, tf.uint8, saturate=True)


@functools.lru_cache(maxsize=None)
def _augmenter(kwargs_json: str) -> Callable[[tf.Tensor, tf.Tensor], tf.Tensor]:
    """:func:`augment_image` as one traced ``tf.function`` per augmentation setting (see ``_frame_decoder``)."""
    kwargs = json.loads(kwargs_json)
    return tf.function(
        lambda images, seed: augment_image(images, seed, kwargs),
        input_signature=[tf.TensorSpec([None, None, None, 3], tf.uint8), tf.TensorSpec([2], tf.int64)],
        autograph=False,
    )


def augment_observation(
    observation: Mapping[str, Any], seed: tf.Tensor, augment_kwargs: Optional[Mapping[str, Any]] = None
) -> dict[str, Any]:
    """Augment every real camera of a decoded observation (padding cameras stay black); one seed per camera."""
    kwargs = DEFAULT_AUGMENT_KWARGS if augment_kwargs is None else augment_kwargs
    augment = _augmenter(json.dumps(kwargs, sort_keys=True))
    out = dict(observation)
    pad = observation.get("pad_mask_dict", {})
    for i, key in enumerate(IMAGE_KEYS):
        if key not in observation:
            continue
        cam_seed = tf.cast(tf.random.experimental.stateless_fold_in(tf.cast(seed, tf.int64), i), tf.int64)
        images = observation[key]
        if key in pad:
            real = tf.reshape(pad[key], [-1])[-1]  # the camera is real or padding for the whole episode
            augmented = tf.cond(real, lambda: augment(images, cam_seed), lambda: images)
        else:
            augmented = augment(images, cam_seed)
        out[key] = tf.ensure_shape(augmented, images.shape)
    return out
