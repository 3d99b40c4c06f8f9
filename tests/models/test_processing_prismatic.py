import json

import numpy as np
import pytest
import torch
from PIL import Image

from prismatic.models.processing_prismatic import PrismaticImageProcessor, PrismaticProcessor
from prismatic.models.backbones.llm.llama2 import TINY_TOKENIZER_DIR, load_tokenizer

DINO = ([0.485, 0.456, 0.406], [0.229, 0.224, 0.225])
SIGLIP = ([0.5] * 3, [0.5] * 3)


def fused_processor(strategy: str = "resize-naive", size: int = 224) -> PrismaticImageProcessor:
    return PrismaticImageProcessor(use_fused_vision_backbone=True, image_resize_strategy=strategy,
                                   input_sizes=[[3, size, size]] * 2, means=[DINO[0], SIGLIP[0]], stds=[DINO[1], SIGLIP[1]])


def test_constant_image_normalizes_to_hand_computed_values() -> None:
    color = (200, 100, 50)
    img = Image.new("RGB", (320, 256), color)
    pv = fused_processor().transform(img)
    assert pv.shape == (6, 224, 224)
    for c in range(3):
        dino = (color[c] / 255 - DINO[0][c]) / DINO[1][c]
        siglip = (color[c] / 255 - 0.5) / 0.5
        torch.testing.assert_close(pv[c], torch.full((224, 224), dino), atol=1e-6, rtol=0)
        torch.testing.assert_close(pv[3 + c], torch.full((224, 224), siglip), atol=1e-6, rtol=0)


@pytest.mark.parametrize("threads", [1, 2])
def test_transform_is_torchvisions_bit_for_bit_at_any_thread_count(threads) -> None:
    """The normalization runs in numpy (no intra-op threads); its pixels equal torchvision's to_tensor + normalize."""
    import torchvision.transforms.functional as TVF

    rng = np.random.default_rng(0)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for size in (224, 37):
            img = Image.fromarray(rng.integers(0, 256, (size, size + 5, 3), dtype=np.uint8))
            ours = fused_processor(size=size).transform(img)
            resized = TVF.resize(img, [size, size], interpolation=TVF.InterpolationMode.BICUBIC, antialias=True)
            theirs = torch.cat([TVF.normalize(TVF.to_tensor(resized), m, s) for m, s in (DINO, SIGLIP)])
            assert ours.dtype == torch.float32 and ours.is_contiguous() and torch.equal(ours, theirs)
    finally:
        torch.set_num_threads(before)


def test_resize_is_bicubic_antialiased() -> None:
    rng = np.random.default_rng(0)
    arr = rng.integers(0, 256, (64, 96, 3), dtype=np.uint8)
    proc = PrismaticImageProcessor(image_resize_strategy="resize-naive", input_sizes=[[3, 32, 32]])
    expected = np.asarray(Image.fromarray(arr).resize((32, 32), Image.BICUBIC), dtype=np.float32) / 255
    torch.testing.assert_close(proc.transform(arr), torch.from_numpy((expected - 0.5) / 0.5).permute(2, 0, 1),
                               atol=1e-6, rtol=0)


def test_letterbox_pads_with_the_mean_colour() -> None:
    img = Image.new("RGB", (100, 50), (255, 255, 255))
    proc = PrismaticImageProcessor(image_resize_strategy="letterbox", input_sizes=[[3, 100, 100]],
                                   means=[DINO[0]], stds=[[1.0, 1.0, 1.0]])
    assert proc.tvf_letterbox_fill == [124, 116, 104]
    pv = proc.transform(img)
    # top rows are padding (fill / 255 - mean), the centre is the white image (1 - mean)
    torch.testing.assert_close(pv[:, 5, 50], torch.tensor([124 / 255, 116 / 255, 104 / 255]) - torch.tensor(DINO[0]),
                               atol=1e-6, rtol=0)
    torch.testing.assert_close(pv[:, 50, 50], 1 - torch.tensor(DINO[0]), atol=1e-6, rtol=0)


def test_stored_tvf_params_are_applied_as_stored() -> None:
    bf16_mean, bf16_std = [0.484375, 0.455078125, 0.40625], [0.228515625, 0.2236328125, 0.224609375]
    proc = PrismaticImageProcessor(
        image_resize_strategy="resize-naive", input_sizes=[[3, 8, 8]], means=[DINO[0]], stds=[DINO[1]],
        tvf_normalize_params=[{"mean": bf16_mean, "std": bf16_std, "inplace": False}],
    )
    pv = proc.transform(Image.new("RGB", (8, 8), (128, 128, 128)))
    torch.testing.assert_close(pv[:, 0, 0], (128 / 255 - torch.tensor(bf16_mean)) / torch.tensor(bf16_std))


def test_preprocessor_config_fields_round_trip(tmp_path) -> None:
    proc = PrismaticProcessor(fused_processor(), load_tokenizer(TINY_TOKENIZER_DIR))
    proc.save_pretrained(tmp_path)
    cfg = json.loads((tmp_path / "preprocessor_config.json").read_text())
    for key in ("image_processor_type", "processor_class", "use_fused_vision_backbone", "image_resize_strategy",
                "input_sizes", "interpolations", "means", "stds", "tvf_resize_params", "tvf_crop_params",
                "tvf_normalize_params", "tvf_do_letterbox", "tvf_letterbox_fill"):
        assert key in cfg, key
    assert cfg["tvf_resize_params"][0] == {"size": [224, 224], "interpolation": 3, "max_size": None, "antialias": True}
    assert json.loads((tmp_path / "processor_config.json").read_text()) == {"processor_class": "PrismaticProcessor"}
    tok_cfg = json.loads((tmp_path / "tokenizer_config.json").read_text())
    assert tok_cfg["add_bos_token"] is True and tok_cfg["add_eos_token"] is False
    assert tok_cfg["added_tokens_decoder"]["1280"]["content"] == "<PAD>"
    assert json.loads((tmp_path / "added_tokens.json").read_text()) == {"<PAD>": 1280}
    assert (tmp_path / "tokenizer.model").stat().st_size > 0
    loaded = PrismaticProcessor.from_pretrained(tmp_path)
    img = Image.new("RGB", (50, 60), (1, 2, 3))
    torch.testing.assert_close(loaded.image_processor.transform(img), proc.image_processor.transform(img))


@pytest.mark.parametrize("bad", [Image.new("L", (8, 8)), Image.new("RGBA", (8, 8)), np.zeros((8, 8), np.uint8),
                                 np.zeros((8, 8, 3), np.float32), np.zeros((8, 8, 4), np.uint8)])
def test_non_rgb_images_are_clear_errors(bad) -> None:
    with pytest.raises(ValueError, match="RGB"):
        fused_processor().transform(bad)


def test_processor_batches_text_and_images() -> None:
    proc = PrismaticProcessor(fused_processor(size=112), load_tokenizer(TINY_TOKENIZER_DIR))
    img = np.zeros((32, 32, 3), np.uint8)
    out = proc(["In: a?\nOut:", "In: a much longer prompt here?\nOut:"], [img, img])
    assert out["pixel_values"].shape == (2, 6, 112, 112)
    assert out["input_ids"].shape == out["attention_mask"].shape and out["attention_mask"][0, -1] == 0
    with pytest.raises(ValueError, match="one image per prompt"):
        proc(["a", "b"], [img])
