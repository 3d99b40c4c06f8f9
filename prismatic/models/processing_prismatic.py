"""Image processor and processor with the released ``preprocessor_config.json`` fields (SPEC §1, §4).

The image transform is the one used for training too: the data pipeline is handed ``image_processor.transform``.
When a file carries ``tvf_*`` parameters (the release's bf16-rounded DINO normalization, say), those are what
is applied, exactly as stored.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torchvision.transforms.functional as TVF
from PIL import Image
from torchvision.transforms import InterpolationMode
from transformers import BatchFeature, ProcessorMixin
from transformers.image_processing_utils import BaseImageProcessor

from prismatic.models.backbones.vision.featurizer import get_vision_specs
from prismatic.models.policy_settings import load_policy_settings
from prismatic.vla.policy_settings import PolicySettings

PIL_TO_TV_INTERPOLATION = {0: InterpolationMode.NEAREST, 1: InterpolationMode.LANCZOS, 2: InterpolationMode.BILINEAR,
                           3: InterpolationMode.BICUBIC, 4: InterpolationMode.BOX, 5: InterpolationMode.HAMMING}
NAME_TO_PIL_INTERPOLATION = {"nearest": 0, "lanczos": 1, "bilinear": 2, "bicubic": 3, "box": 4, "hamming": 5}
RESIZE_STRATEGIES = ("resize-naive", "letterbox", "resize-crop")


def letterbox_pad(image: Image.Image, fill: Sequence[int]) -> Image.Image:
    """Pad to a square, centred, with ``fill`` (the mean colour), as Prismatic's ``letterbox`` strategy does."""
    w, h = image.size
    side = max(w, h)
    if w == h:
        return image
    canvas = Image.new("RGB", (side, side), tuple(int(c) for c in fill))
    canvas.paste(image, ((side - w) // 2, (side - h) // 2))
    return canvas


def to_pil_rgb(image: Any) -> Image.Image:
    """Accept a PIL RGB image or a uint8 ``H x W x 3`` array; anything else is a clear error."""
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected a uint8 H x W x 3 RGB array, got dtype {image.dtype} and shape {image.shape}")
        image = Image.fromarray(image)
    if not isinstance(image, Image.Image):
        raise TypeError(f"expected a PIL.Image or a numpy uint8 array, got {type(image).__name__}")
    if image.mode != "RGB":
        raise ValueError(f"expected an RGB image, got mode {image.mode!r}; convert it with image.convert('RGB')")
    if image.width < 1 or image.height < 1:
        raise ValueError(f"image is empty ({image.width} x {image.height})")
    return image


def normalized_chw(image: Image.Image, mean: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """``TVF.normalize(TVF.to_tensor(image), mean, std)``, bit for bit, as a float32 ``[3, H, W]`` array.

    In numpy rather than torch because torch splits these element-wise ops over its intra-op threads: in training
    this runs per frame beside tf.data's threads, and with two torch threads on a busy 2-core CPU OpenMP's waits made
    it 3-20x slower per frame (docs/benchmarks.md). The operations and their float32 rounding are torchvision's.
    """
    return normalized_from_unit(unit_pixels(image), mean, std)


def unit_pixels(image: Image.Image) -> np.ndarray:
    """``TVF.to_tensor``'s values, ``[H, W, 3]`` float32 in [0, 1] (shared by towers that see the same image)."""
    return np.asarray(image, dtype=np.float32) / np.float32(255)


def normalized_from_unit(pixels: np.ndarray, mean: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """``TVF.normalize`` of :func:`unit_pixels`' output, as a float32 ``[3, H, W]`` array."""
    pixels = (pixels - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(pixels.transpose(2, 0, 1))


class PrismaticImageProcessor(BaseImageProcessor):
    """Resize (or letterbox), centre crop and normalize once per vision backbone; stack along channels."""

    model_input_names = ["pixel_values"]

    def __init__(
        self,
        use_fused_vision_backbone: bool = False,
        image_resize_strategy: str = "letterbox",
        input_sizes: list[list[int]] | None = None,
        interpolations: list[str] | None = None,
        means: list[list[float]] | None = None,
        stds: list[list[float]] | None = None,
        tvf_resize_params: list[dict[str, Any]] | None = None,
        tvf_crop_params: list[dict[str, Any]] | None = None,
        tvf_normalize_params: list[dict[str, Any]] | None = None,
        tvf_do_letterbox: bool | None = None,
        tvf_letterbox_fill: list[int] | None = None,
        num_images_in_input: int = 1,
        **kwargs: Any,
    ) -> None:
        if image_resize_strategy not in RESIZE_STRATEGIES:
            raise ValueError(f"unknown image_resize_strategy {image_resize_strategy!r}; use one of {RESIZE_STRATEGIES}")
        n = 2 if use_fused_vision_backbone else 1
        self.use_fused_vision_backbone = use_fused_vision_backbone
        self.image_resize_strategy = image_resize_strategy
        self.input_sizes = [list(s) for s in (input_sizes or [[3, 224, 224]] * n)]
        self.interpolations = list(interpolations or ["bicubic"] * n)
        self.means = [list(m) for m in (means or [[0.5, 0.5, 0.5]] * n)]
        self.stds = [list(s) for s in (stds or [[0.5, 0.5, 0.5]] * n)]
        self.tvf_resize_params = tvf_resize_params or [
            {"size": s[-1] if image_resize_strategy == "resize-crop" else s[-2:], "interpolation": NAME_TO_PIL_INTERPOLATION[i], "max_size": None, "antialias": True}
            for s, i in zip(self.input_sizes, self.interpolations)
        ]
        self.tvf_crop_params = tvf_crop_params or [{"output_size": s[-2:]} for s in self.input_sizes]
        self.tvf_normalize_params = tvf_normalize_params or [
            {"mean": m, "std": s, "inplace": False} for m, s in zip(self.means, self.stds)
        ]
        self.tvf_do_letterbox = image_resize_strategy == "letterbox" if tvf_do_letterbox is None else tvf_do_letterbox
        self.tvf_letterbox_fill = tvf_letterbox_fill
        #: camera views per observation; several are transformed alike and stacked along channels, in order
        self.num_images_in_input = int(num_images_in_input)
        if self.tvf_do_letterbox and self.tvf_letterbox_fill is None:
            self.tvf_letterbox_fill = [int(round(255 * c)) for c in self.means[0]]
        super().__init__(**kwargs)

    FIELDS = ("use_fused_vision_backbone", "image_resize_strategy", "input_sizes", "interpolations", "means", "stds",
              "tvf_resize_params", "tvf_crop_params", "tvf_normalize_params", "tvf_do_letterbox", "tvf_letterbox_fill")

    def to_dict(self) -> dict[str, Any]:
        """Every field of the released file, ``None`` values included (``num_images_in_input`` only when > 1, so
        single-view files stay byte-for-byte the release's)."""
        out = {**super().to_dict(), **{k: getattr(self, k) for k in self.FIELDS}}
        if self.num_images_in_input == 1:
            out.pop("num_images_in_input", None)
        return out

    @classmethod
    def from_model_config(cls, config: Any) -> "PrismaticImageProcessor":
        """The processor a model config implies (sizes from ``image_sizes``, normalization from the backbone id)."""
        specs = get_vision_specs(config.vision_backbone_id)
        return cls(
            use_fused_vision_backbone=config.use_fused_vision_backbone,
            image_resize_strategy=config.image_resize_strategy,
            input_sizes=[[3, size, size] for size in config.image_sizes],
            interpolations=["bicubic"] * len(specs),
            means=[list(s.mean) for s in specs],
            stds=[list(s.std) for s in specs],
            num_images_in_input=getattr(config, "num_images_in_input", 1),
        )

    def transform(self, image: Image.Image | np.ndarray) -> torch.Tensor:
        """One image -> ``[3 * n_backbones, H, W]`` float tensor (the training and inference transform)."""
        image = to_pil_rgb(image)
        if self.tvf_do_letterbox:
            image = letterbox_pad(image, self.tvf_letterbox_fill)
        views = []
        # the fused towers usually resize and crop alike (DINOv2 and SigLIP at 224): that work is done once, and
        # only the normalization differs (the values are the same as doing it per tower)
        shared: dict[str, np.ndarray] = {}
        for resize, crop, norm in zip(self.tvf_resize_params, self.tvf_crop_params, self.tvf_normalize_params):
            key = repr((sorted(resize.items()), crop["output_size"]))
            if key not in shared:
                resize = dict(resize)
                interpolation = resize.pop("interpolation", 3)
                if isinstance(interpolation, int):
                    interpolation = PIL_TO_TV_INTERPOLATION[interpolation]
                size = resize.pop("size")
                img = TVF.resize(image, size=list(size) if isinstance(size, (list, tuple)) else size,
                                 interpolation=interpolation, **resize)
                shared[key] = unit_pixels(TVF.center_crop(img, output_size=list(crop["output_size"])))
            views.append(normalized_from_unit(shared[key], norm["mean"], norm["std"]))
        return torch.from_numpy(np.concatenate(views, axis=0))

    def __call__(self, images: Any, return_tensors: str | None = "pt", **kwargs: Any) -> BatchFeature:
        return self.preprocess(images, return_tensors=return_tensors, **kwargs)

    def observations(self, images: Any) -> list[list[Any]]:
        """``images`` as a list of observations, each a list of ``num_images_in_input`` views. One view: an image
        or a list of images (a batch). Several: ``[primary, wrist]`` (one observation) or a list of those."""
        n = self.num_images_in_input
        if n == 1:
            return [[img] for img in (images if isinstance(images, (list, tuple)) else [images])]
        if isinstance(images, (list, tuple)) and images and not isinstance(images[0], (list, tuple)):
            images = [images]
        if not isinstance(images, (list, tuple)) or any(not isinstance(o, (list, tuple)) or len(o) != n
                                                        for o in images):
            raise ValueError(f"this model takes {n} camera views per observation: pass images=[primary, wrist, ...] "
                             f"({n} images) for one prompt, or a list of such lists for a batch")
        return [list(o) for o in images]

    def preprocess(self, images: Any, return_tensors: str | None = "pt", **_: Any) -> BatchFeature:
        obs = self.observations(images)
        pixel_values = torch.stack([torch.cat([self.transform(img) for img in views], dim=0) for views in obs])
        return BatchFeature(data={"pixel_values": pixel_values}, tensor_type=return_tensors)


class PrismaticProcessor(ProcessorMixin):
    """Tokenizer + image processor; called as ``processor(text, images)`` like the release.

    A checkpoint's ``policy_settings.json`` (read by :meth:`from_pretrained`) decides what inference does to a
    camera frame before the image transform: the centre crop for a model trained on random crops
    (:meth:`PolicySettings.inference_view`). Without the file, frames go to the transform as they are (the release).
    """

    def __init__(self, image_processor: PrismaticImageProcessor | None = None, tokenizer: Any = None, **kwargs: Any) -> None:
        super().__init__(image_processor, tokenizer, **kwargs)
        #: the checkpoint's policy settings (None: a released checkpoint, frames unchanged)
        self.policy_settings: PolicySettings | None = None

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: Any, *args: Any, **kwargs: Any) -> "PrismaticProcessor":
        processor = super().from_pretrained(pretrained_model_name_or_path, *args, **kwargs)
        processor.policy_settings = load_policy_settings(pretrained_model_name_or_path)
        return processor

    def __call__(
        self,
        text: str | list[str],
        images: Any,
        padding: bool | str = False,
        truncation: bool | None = None,
        max_length: int | None = None,
        return_tensors: str | None = "pt",
        policy_settings: PolicySettings | None = None,
        **_: Any,
    ) -> BatchFeature:
        """Token ids, attention mask and ``pixel_values`` for prompts and their observations. ``policy_settings``
        overrides the checkpoint's (a server flag, say)."""
        texts = [text] if isinstance(text, str) else list(text)
        observations = self.image_processor.observations(images)
        settings = policy_settings or self.policy_settings
        if settings is not None:
            observations = [[settings.inference_view(to_pil_rgb(view)) for view in views] for views in observations]
        if len(texts) != len(observations):
            what = "image" if self.image_processor.num_images_in_input == 1 else "observation (list of views)"
            raise ValueError(f"got {len(texts)} prompts and {len(observations)} {what}s; pass one {what} per prompt")
        if len(texts) > 1 and not padding:
            padding = True
        pixel_values = self.image_processor(observations if self.image_processor.num_images_in_input > 1
                                            else [o[0] for o in observations],
                                            return_tensors=return_tensors)["pixel_values"]
        text_inputs = self.tokenizer(texts, return_tensors=return_tensors, padding=padding, truncation=truncation,
                                     max_length=max_length)
        return BatchFeature(data={**text_inputs, "pixel_values": pixel_values})

    def batch_decode(self, *args: Any, **kwargs: Any) -> list[str]:
        return self.tokenizer.batch_decode(*args, **kwargs)

    def decode(self, *args: Any, **kwargs: Any) -> str:
        return self.tokenizer.decode(*args, **kwargs)

    def save_pretrained(self, save_directory: str | os.PathLike, **kwargs: Any) -> list[str]:
        """Write the released layout: ``preprocessor_config.json``, ``processor_config.json`` and the Llama
        tokenizer files (``tokenizer.model``, ``tokenizer.json``, ``tokenizer_config.json``,
        ``special_tokens_map.json``, ``added_tokens.json``)."""
        out = Path(save_directory)
        out.mkdir(parents=True, exist_ok=True)
        self.image_processor.save_pretrained(out)
        preprocessor_file = out / "preprocessor_config.json"
        preprocessor = json.loads(preprocessor_file.read_text())
        preprocessor["processor_class"] = type(self).__name__
        preprocessor_file.write_text(json.dumps(preprocessor, indent=2, sort_keys=True) + "\n")
        (out / "processor_config.json").write_text(json.dumps({"processor_class": type(self).__name__}, indent=2) + "\n")
        write_llama_tokenizer_files(self.tokenizer, out)
        return [str(out / f) for f in sorted(os.listdir(out))]

    @property
    def model_input_names(self) -> list[str]:
        return list(dict.fromkeys(self.tokenizer.model_input_names + self.image_processor.model_input_names))


def write_llama_tokenizer_files(tokenizer: Any, out: Path) -> None:
    """The tokenizer files of the released checkpoints; transformers 5 alone writes only the first two."""
    tokenizer.save_pretrained(out)
    vocab_file = getattr(tokenizer, "vocab_file", None)
    if vocab_file and Path(vocab_file).is_file() and Path(vocab_file).resolve() != (out / "tokenizer.model").resolve():
        shutil.copyfile(vocab_file, out / "tokenizer.model")
    added = {tok.content: idx for idx, tok in tokenizer.added_tokens_decoder.items() if idx >= tokenizer.vocab_size}
    (out / "added_tokens.json").write_text(json.dumps(added, indent=2) + "\n")
    (out / "special_tokens_map.json").write_text(json.dumps(
        {k: {"content": v, "lstrip": False, "normalized": False, "rstrip": False, "single_word": False}
         for k, v in tokenizer.special_tokens_map.items() if isinstance(v, str)}, indent=2) + "\n")
    config_file = out / "tokenizer_config.json"
    config = json.loads(config_file.read_text())
    config.update({
        "add_bos_token": True, "add_eos_token": False, "padding_side": tokenizer.padding_side,
        "model_max_length": tokenizer.model_max_length, "tokenizer_class": "LlamaTokenizer",
        "added_tokens_decoder": {
            str(idx): {"content": tok.content, "lstrip": tok.lstrip, "normalized": tok.normalized,
                       "rstrip": tok.rstrip, "single_word": tok.single_word, "special": tok.special}
            for idx, tok in sorted(tokenizer.added_tokens_decoder.items())
        },
    })
    config.pop("is_local", None)
    config.pop("local_files_only", None)
    config_file.write_text(json.dumps(config, indent=2) + "\n")
