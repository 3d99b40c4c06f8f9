import json
import shutil

import numpy as np
import pytest
import torch
from tiny_models import random_image

from prismatic.models import OpenVLAConfig, OpenVLAForActionPrediction
from prismatic.models.checkpoint import check_checkpoint_dir, load_checkpoint, save_checkpoint
from prismatic.vla.prompting import vla_prompt

RELEASED_FILES = {"config.json", "model.safetensors.index.json", "preprocessor_config.json", "processor_config.json",
                  "tokenizer.model", "tokenizer.json", "tokenizer_config.json", "special_tokens_map.json",
                  "added_tokens.json", "dataset_statistics.json", "generation_config.json"}

# config.json of the released openvla/openvla-7b, as published (norm_stats shortened to one dataset)
RELEASED_CONFIG = {
    "arch_specifier": "no-align+fused-gelu-mlp",
    "architectures": ["OpenVLAForActionPrediction"],
    "auto_map": {"AutoConfig": "configuration_prismatic.OpenVLAConfig",
                 "AutoModelForVision2Seq": "modeling_prismatic.OpenVLAForActionPrediction"},
    "hf_llm_id": "meta-llama/Llama-2-7b-hf", "image_resize_strategy": "resize-naive",
    "image_sizes": [224, 224], "llm_backbone_id": "llama2-7b-pure", "llm_max_length": 2048, "model_type": "openvla",
    "n_action_bins": 256,
    "norm_stats": {"bridge_orig": {"action": {"mask": [True] * 6 + [False], "max": [1.0] * 7, "mean": [0.0] * 7,
                                              "min": [-1.0] * 7, "q01": [-0.5] * 7, "q99": [0.5] * 7, "std": [1.0] * 7},
                                   "num_trajectories": 60064, "num_transitions": 2135463}},
    "output_projector_states": False, "pad_to_multiple_of": 64, "pad_token_id": 32000,
    "text_config": {"model_type": "llama", "pad_token_id": 32000, "torch_dtype": "bfloat16", "vocab_size": 32064},
    "timm_model_ids": ["vit_large_patch14_reg4_dinov2.lvd142m", "vit_so400m_patch14_siglip_224"],
    "timm_override_act_layers": [None, None], "torch_dtype": "bfloat16", "transformers_version": "4.40.1",
    "use_fused_vision_backbone": True, "vision_backbone_id": "dinosiglip-vit-so-224px",
}


def test_released_layout_files(tiny_vla_dir) -> None:
    files = {p.name for p in tiny_vla_dir.iterdir()}
    assert RELEASED_FILES <= files
    shards = sorted(f for f in files if f.startswith("model-0"))
    assert len(shards) > 1 and all(f.endswith(f"-of-{len(shards):05d}.safetensors") for f in shards)
    generation = json.loads((tiny_vla_dir / "generation_config.json").read_text())
    assert (generation["bos_token_id"], generation["eos_token_id"], generation["pad_token_id"]) == (1, 2, 1280)
    config = json.loads((tiny_vla_dir / "config.json").read_text())
    for key in set(RELEASED_CONFIG) - {"auto_map", "transformers_version", "torch_dtype"}:
        assert key in config, key
    index = json.loads((tiny_vla_dir / "model.safetensors.index.json").read_text())["weight_map"]
    assert "vision_backbone.featurizer.blocks.0.ls1.scale_factor" in index
    assert "vision_backbone.fused_featurizer.blocks.0.attn.qkv.weight" in index
    assert {"projector.fc3.weight", "language_model.lm_head.weight", "language_model.model.embed_tokens.weight"} <= set(index)


def test_save_then_load_gives_identical_actions(tiny_vla, tiny_vla_dir, rng) -> None:
    model, processor = tiny_vla
    loaded, loaded_processor = load_checkpoint(tiny_vla_dir)
    for instruction in ("open the drawer", "press the button"):
        img = random_image(rng)
        expected = model.predict_action(**processor(vla_prompt(instruction), img), unnorm_key="tiny_ds")
        got = loaded.predict_action(**loaded_processor(vla_prompt(instruction), img), unnorm_key="tiny_ds")
        np.testing.assert_array_equal(got, expected)


def test_model_card_snippet_runs_without_remote_code(tiny_vla, tiny_vla_dir, rng) -> None:
    from transformers import AutoModelForImageTextToText, AutoProcessor

    path, image = str(tiny_vla_dir), random_image(rng)
    prompt = vla_prompt("open the drawer")
    processor = AutoProcessor.from_pretrained(path)
    vla = AutoModelForImageTextToText.from_pretrained(path, dtype=torch.bfloat16)
    inputs = processor(prompt, image).to("cpu", dtype=torch.bfloat16)
    action = vla.predict_action(**inputs, unnorm_key="tiny_ds", do_sample=False)
    assert type(vla).__name__ == "OpenVLAForActionPrediction" and vla.dtype == torch.bfloat16
    assert action.shape == (7,) and np.isfinite(action).all()
    assert inputs["input_ids"].dtype == torch.long  # .to(dtype=...) casts only the floating tensors


def test_released_config_json_builds_the_7b_model(tmp_path) -> None:
    (tmp_path / "config.json").write_text(json.dumps(RELEASED_CONFIG))
    config = OpenVLAConfig.from_pretrained(tmp_path)
    text = config.text_config
    assert (text.hidden_size, text.num_hidden_layers, text.intermediate_size, text.vocab_size) == (4096, 32, 11008, 32064)
    assert config.timm_model_kwargs == [{}, {}] and config.space_token_id == 29871
    with torch.device("meta"):
        model = OpenVLAForActionPrediction(config)
    assert sum(p.numel() for p in model.parameters()) == pytest.approx(7.54e9, rel=0.005)
    assert model.base_vocab_size == 32000 and model.action_tokenizer.action_token_begin_idx == 31743
    assert model.get_action_dim("bridge_orig") == 7


def test_hand_written_release_style_directory_loads(tiny_vla, tiny_vla_dir, tmp_path, rng) -> None:
    """Files as the release writes them: remote-code auto_map, torch_dtype, bf16-rounded tvf normalization."""
    model, _ = tiny_vla
    ckpt = tmp_path / "release-style"
    shutil.copytree(tiny_vla_dir, ckpt)
    config = json.loads((ckpt / "config.json").read_text())
    config.update({"auto_map": RELEASED_CONFIG["auto_map"], "torch_dtype": "float32", "transformers_version": "4.40.1"})
    config.pop("timm_model_kwargs")  # not a released field: must then come from the backbone id
    (ckpt / "config.json").write_text(json.dumps(config))
    pre = json.loads((ckpt / "preprocessor_config.json").read_text())
    bf16_mean = [0.484375, 0.455078125, 0.40625]
    pre["tvf_normalize_params"][0]["mean"] = bf16_mean
    pre["auto_map"] = {"AutoImageProcessor": "processing_prismatic.PrismaticImageProcessor"}
    (ckpt / "preprocessor_config.json").write_text(json.dumps(pre))
    loaded, processor = load_checkpoint(ckpt)
    assert loaded.config.timm_model_kwargs == model.config.timm_model_kwargs
    img = random_image(rng)
    pv = processor(vla_prompt("x"), img)["pixel_values"][0]
    _, original = load_checkpoint(tiny_vla_dir)
    pv_original = original(vla_prompt("x"), img)["pixel_values"][0]
    std = torch.tensor(pre["tvf_normalize_params"][0]["std"]).view(3, 1, 1)
    # both undo to the same resized image in [0, 1]: the stored (bf16-rounded) mean is the one applied
    torch.testing.assert_close(pv[:3] * std + torch.tensor(bf16_mean).view(3, 1, 1),
                               pv_original[:3] * std + torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1))
    assert not torch.allclose(pv[:3], pv_original[:3])
    np.testing.assert_array_equal(
        loaded.predict_action(**processor(vla_prompt("open the drawer"), img), unnorm_key="tiny_ds"),
        loaded.predict_action(**processor(vla_prompt("open the drawer"), img), unnorm_key="tiny_ds"),
    )


def test_missing_files_are_clear_errors(tiny_vla_dir, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "nothing-here")
    broken = tmp_path / "broken"
    shutil.copytree(tiny_vla_dir, broken)
    (broken / "preprocessor_config.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"missing \['preprocessor_config.json'\]"):
        check_checkpoint_dir(broken)


def test_save_never_leaves_a_partial_directory(tiny_vla, tmp_path, monkeypatch) -> None:
    model, processor = tiny_vla
    out = save_checkpoint(model, processor, tmp_path / "ckpt")
    before = sorted(p.name for p in out.iterdir())

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(type(processor), "save_pretrained", fail)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(model, processor, out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == before  # the old checkpoint is intact
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]  # and no temporary directory is left behind
    with pytest.raises(FileExistsError):
        save_checkpoint(model, processor, out)
