"""Pretrained initialization: tiny timm towers, a tiny HF Llama and a tiny prismatic-vlms run, written here, load
bit-exactly into a tiny OpenVLA; every wrong kind of path fails with an error that names the right flag."""

import json
from pathlib import Path

import pytest
import timm
import torch
from safetensors.torch import save_file
from timm.layers import resample_abs_pos_embed
from tiny_models import TINY_MODEL
from transformers import LlamaConfig, LlamaForCausalLM

from prismatic.conf.models import ModelConfig
from prismatic.models.materialize import build_tokenizer, build_vla, vla_config
from prismatic.models.pretrained import (
    initialize_pretrained,
    load_llm_weights,
    load_prismatic_vlm,
    load_vision_weights,
)

SINGLE_MODEL = "tiny-siglip+tiny-llama"
LLM_FIELDS = ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
              "max_position_embeddings")


@pytest.fixture(scope="module")
def tokenizer():
    return build_tokenizer(ModelConfig.named(TINY_MODEL))


def make_model(tokenizer, model_id: str = TINY_MODEL, seed: int = 0):
    torch.manual_seed(seed)
    return build_vla(vla_config(ModelConfig.named(model_id), tokenizer=tokenizer))


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def perturb(module: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Make every tensor distinct from any initialization (LayerNorm ones, LayerScale constants ...)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=gen))
    return module


def timm_vit(model, tower: int, seed: int = 1, **overrides):
    cfg = model.config
    kwargs = {"num_classes": 0, "img_size": cfg.image_sizes[tower], **cfg.timm_model_kwargs[tower], **overrides}
    return perturb(timm.create_model(cfg.timm_model_ids[tower], pretrained=False, **kwargs), seed)


def ours(key: str) -> str:
    return key.replace(".gamma", ".scale_factor")


def assert_unchanged(model, before: dict[str, torch.Tensor], prefixes: tuple[str, ...]) -> None:
    changed = [k for k, v in model.state_dict().items() if k.startswith(prefixes) and not torch.equal(v, before[k])]
    assert not changed


def tiny_llama_dir(model, path: Path, seed: int = 2, **overrides) -> tuple[Path, dict[str, torch.Tensor]]:
    ours_cfg = model.language_model.config
    fields = {f: getattr(ours_cfg, f) for f in LLM_FIELDS}
    cfg = LlamaConfig(**{**fields, "vocab_size": model.base_vocab_size, **overrides})
    llm = perturb(LlamaForCausalLM(cfg), seed)
    llm.save_pretrained(path, max_shard_size="200KB")
    return path, snapshot(llm)


def write_prismatic(path: Path, source, with_vision: bool = True,
                    names: tuple[str, ...] = ("dino_featurizer", "siglip_featurizer"), **config_overrides) -> Path:
    """``source``'s weights in the prismatic-vlms run layout."""
    sd = source.state_dict()
    projector = {f"projector.{2 * (int(k[2]) - 1)}.{k.split('.')[-1]}": v for k, v in
                 ((k.removeprefix("projector."), v) for k, v in sd.items() if k.startswith("projector."))}
    groups = {"projector": projector,
              "llm_backbone": {"llm." + k.removeprefix("language_model."): v for k, v in sd.items()
                               if k.startswith("language_model.")}}
    if with_vision:
        towers = {"vision_backbone.featurizer.": names[0] + ".", "vision_backbone.fused_featurizer.": names[-1] + "."}
        groups["vision_backbone"] = {
            towers[p] + k.removeprefix(p).replace(".scale_factor", ".gamma"): v
            for k, v in sd.items() for p in towers if k.startswith(p)}
    cfg = source.config
    model_cfg = {"model_id": "tiny-prism", "vision_backbone_id": cfg.vision_backbone_id,
                 "llm_backbone_id": cfg.llm_backbone_id, "arch_specifier": cfg.arch_specifier,
                 "image_resize_strategy": cfg.image_resize_strategy, "llm_max_length": cfg.llm_max_length,
                 **config_overrides}
    (path / "checkpoints").mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"model": model_cfg, "dataset": {"type": "llava-v15"}}))
    torch.save({"model": groups}, path / "checkpoints" / "latest-checkpoint.pt")
    return path


# === Vision towers ===
def test_vision_weights_load_bit_exactly(tmp_path, tokenizer) -> None:
    model = make_model(tokenizer)
    before = snapshot(model)
    dino, siglip = timm_vit(model, 0), timm_vit(model, 1)
    save_file(dino.state_dict(), tmp_path / "dino.safetensors")
    (tmp_path / "siglip").mkdir()  # a timm hub folder with a torch file
    torch.save(siglip.state_dict(), tmp_path / "siglip" / "pytorch_model.bin")
    (tmp_path / "siglip" / "config.json").write_text(json.dumps({"architecture": "vit_so400m_patch14_siglip_224"}))

    lines = load_vision_weights(model, [tmp_path / "dino.safetensors", tmp_path / "siglip"])

    assert len(lines) == 2 and "featurizer" in lines[0] and "fused_featurizer" in lines[1]
    for tower, vit in ((model.vision_backbone.featurizer, dino), (model.vision_backbone.fused_featurizer, siglip)):
        got = tower.state_dict()
        assert set(got) == {ours(k) for k in vit.state_dict()}
        assert all(torch.equal(got[ours(k)], v) for k, v in vit.state_dict().items())
    assert any(".scale_factor" in k for k in model.vision_backbone.featurizer.state_dict())
    assert_unchanged(model, before, ("projector.", "language_model."))


def test_vision_head_dropped_and_pos_embed_resampled(tmp_path, tokenizer) -> None:
    model = make_model(tokenizer)
    dino = timm_vit(model, 0, num_classes=10, img_size=168)  # a 12 x 12 grid, as DINOv2's 518 px is 37 x 37
    siglip = timm_vit(model, 1, num_classes=7)
    save_file(dino.state_dict(), tmp_path / "dino.safetensors")
    save_file(siglip.state_dict(), tmp_path / "siglip.safetensors")

    lines = load_vision_weights(model, [tmp_path / "dino.safetensors", tmp_path / "siglip.safetensors"])

    assert "pos_embed resampled (1, 144, 48) -> (1, 64, 48)" in lines[0]
    assert "classifier head.bias/head.weight dropped" in lines[0]
    got = model.vision_backbone.featurizer.state_dict()
    expected_pos = resample_abs_pos_embed(dino.pos_embed.detach(), new_size=(8, 8), num_prefix_tokens=0)
    assert torch.equal(got["pos_embed"], expected_pos)
    for key, value in dino.state_dict().items():
        if key != "pos_embed" and not key.startswith("head."):
            assert torch.equal(got[ours(key)], value), key
    assert "head.weight" not in got
    fused = model.vision_backbone.fused_featurizer.state_dict()
    assert all(torch.equal(fused[k], v) for k, v in siglip.state_dict().items() if not k.startswith("head."))


def test_vision_single_backbone(tmp_path, tokenizer) -> None:
    model = make_model(tokenizer, SINGLE_MODEL)
    siglip = timm_vit(model, 0)
    save_file(siglip.state_dict(), tmp_path / "siglip.safetensors")
    load_vision_weights(model, [tmp_path / "siglip.safetensors"])
    got = model.vision_backbone.featurizer.state_dict()
    assert all(torch.equal(got[k], v) for k, v in siglip.state_dict().items())


def test_vision_open_clip_folder(tmp_path, tokenizer) -> None:
    """The open_clip layout of timm's SigLIP hub folders: the tower under ``visual.trunk.``, beside a text tower."""
    model = make_model(tokenizer, SINGLE_MODEL)
    siglip = timm_vit(model, 0)
    (tmp_path / "siglip").mkdir()
    state = {"visual.trunk." + k: v for k, v in siglip.state_dict().items()}
    state["text.token_embedding.weight"] = torch.ones(3)
    torch.save(state, tmp_path / "siglip" / "open_clip_pytorch_model.bin")
    load_vision_weights(model, [tmp_path / "siglip"])
    got = model.vision_backbone.featurizer.state_dict()
    assert all(torch.equal(got[k], v) for k, v in siglip.state_dict().items())


def test_vision_wrong_inputs(tmp_path, tokenizer, tiny_vla_dir) -> None:
    model = make_model(tokenizer)
    dino_file, siglip_file = tmp_path / "dino.safetensors", tmp_path / "siglip.safetensors"
    save_file(timm_vit(model, 0).state_dict(), dino_file)
    save_file(timm_vit(model, 1).state_dict(), siglip_file)
    with pytest.raises(ValueError, match=r"got 1 path\(s\) for 2 vision tower\(s\)"):
        load_vision_weights(model, [dino_file])
    with pytest.raises(ValueError, match=r"vision tower 1 \(featurizer, vit_large_patch14_reg4_dinov2.lvd142m\): "
                                         r".*siglip.safetensors does not match.*missing.*cls_token.*unexpected.*"
                                         r"attn_pool.*Fix: .*timm_model_ids"):
        load_vision_weights(model, [siglip_file, dino_file])
    small = timm.create_model(model.config.timm_model_ids[1], pretrained=False, num_classes=0, img_size=112,
                              embed_dim=24, depth=3, num_heads=3)
    save_file(small.state_dict(), tmp_path / "small.safetensors")
    with pytest.raises(ValueError, match=r"vision tower 2 .*shape mismatch pos_embed \(1, 64, 24\) vs ours \(1, 64"):
        load_vision_weights(model, [dino_file, tmp_path / "small.safetensors"])
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_vision_weights(model, [tmp_path / "nope.safetensors", siglip_file])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds none of"):
        load_vision_weights(model, [dino_file, tmp_path / "empty"])
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match="is not a timm checkpoint"):
        load_vision_weights(model, [dino_file, tmp_path / "notes.txt"])
    (tmp_path / "wrong_arch").mkdir()
    (tmp_path / "wrong_arch" / "config.json").write_text(json.dumps({"architecture": "vit_large_patch14_reg4_dinov2"}))
    with pytest.raises(ValueError, match="holds timm architecture 'vit_large_patch14_reg4_dinov2'"):
        load_vision_weights(model, [dino_file, tmp_path / "wrong_arch"])
    llama_dir, _ = tiny_llama_dir(model, tmp_path / "llama")
    with pytest.raises(ValueError, match=r"--vla\.vision_weights expects .* an HF Llama directory; pass it as --vla\.llm_weights"):
        load_vision_weights(model, [llama_dir, siglip_file])
    with pytest.raises(ValueError, match="is an HF openvla checkpoint .*; pass it as --pretrained_checkpoint"):
        load_vision_weights(model, [tiny_vla_dir, siglip_file])


# === LLM ===
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_llm_weights_load_shard_by_shard(tmp_path, tokenizer, dtype) -> None:
    model = make_model(tokenizer).to(dtype)
    before = snapshot(model)
    llm_dir, written = tiny_llama_dir(model, tmp_path / "llama")
    assert len(list(llm_dir.glob("model-*-of-*.safetensors"))) > 1

    (line,) = load_llm_weights(model, llm_dir)

    base = model.base_vocab_size
    got = model.language_model.state_dict()
    assert set(got) == set(written)
    for key, value in written.items():
        if value.shape == got[key].shape:
            assert torch.equal(got[key], value.to(dtype)), key
        else:  # embed_tokens / lm_head: the base rows, then <PAD> and the padding rows as initialized
            assert torch.equal(got[key][:base], value.to(dtype)), key
            assert torch.equal(got[key][base:], before["language_model." + key][base:]), key
    assert f"first {base} of {base + 64} rows" in line
    assert_unchanged(model, before, ("vision_backbone.", "projector."))


def test_llm_weights_from_torch_bin(tmp_path, tokenizer) -> None:
    model = make_model(tokenizer)
    llm_dir, written = tiny_llama_dir(model, tmp_path / "st")
    bin_dir = tmp_path / "bin"
    LlamaConfig.from_pretrained(llm_dir).save_pretrained(bin_dir)
    torch.save(written, bin_dir / "pytorch_model.bin")
    load_llm_weights(model, bin_dir)
    got = model.language_model.state_dict()
    assert all(torch.equal(got[k][: v.shape[0]], v) for k, v in written.items())


def test_llm_wrong_inputs(tmp_path, tokenizer, tiny_vla_dir) -> None:
    model = make_model(tokenizer)
    wide, _ = tiny_llama_dir(model, tmp_path / "wide", hidden_size=64, num_hidden_layers=2)
    with pytest.raises(ValueError, match=r"hidden_size 64 \(dir\) vs 96 \(model\); num_hidden_layers 2 \(dir\) vs 3"):
        load_llm_weights(model, wide)
    vocab, _ = tiny_llama_dir(model, tmp_path / "vocab", vocab_size=1344)
    with pytest.raises(ValueError, match=r"vocab_size 1344 \(dir\) vs base vocab 1280"):
        load_llm_weights(model, vocab)
    save_file(timm_vit(model, 0).state_dict(), tmp_path / "dino.safetensors")
    with pytest.raises(ValueError, match=r"--vla\.llm_weights expects .* is a file; .* belongs in --vla\.vision_weights"):
        load_llm_weights(model, tmp_path / "dino.safetensors")
    with pytest.raises(ValueError, match="is an HF openvla checkpoint .*; pass it as --pretrained_checkpoint"):
        load_llm_weights(model, tiny_vla_dir)
    with pytest.raises(ValueError, match="is a Prismatic VLM run directory; pass it as --pretrained_vlm"):
        load_llm_weights(model, write_prismatic(tmp_path / "prism", model))
    (tmp_path / "timm").mkdir()
    save_file(timm_vit(model, 0).state_dict(), tmp_path / "timm" / "model.safetensors")
    with pytest.raises(ValueError, match=r"is a timm checkpoint folder; pass it as --vla\.vision_weights"):
        load_llm_weights(model, tmp_path / "timm")
    _, written = tiny_llama_dir(model, tmp_path / "full")
    no_weights = tmp_path / "no_weights"
    LlamaConfig.from_pretrained(tmp_path / "full").save_pretrained(no_weights)
    with pytest.raises(FileNotFoundError, match="holds no model.safetensors"):
        load_llm_weights(model, no_weights)
    partial_dir = tmp_path / "partial"
    LlamaConfig.from_pretrained(tmp_path / "full").save_pretrained(partial_dir)
    kept = {k: v for k, v in written.items() if not k.startswith("model.layers.2.")}
    save_file(kept, partial_dir / "model.safetensors")
    with pytest.raises(ValueError, match=r"missing model\.layers\.2\."):
        load_llm_weights(model, partial_dir)


# === Prismatic VLM ===
@pytest.mark.parametrize("model_id,names", [(TINY_MODEL, ("dino_featurizer", "siglip_featurizer")),
                                            (TINY_MODEL, ("featurizer", "fused_featurizer")),
                                            (SINGLE_MODEL, ("featurizer",))])
def test_prismatic_vlm_loads_every_tensor(tmp_path, tokenizer, model_id, names) -> None:
    source = perturb(make_model(tokenizer, model_id, seed=1), seed=3)
    model = make_model(tokenizer, model_id)
    lines = load_prismatic_vlm(model, write_prismatic(tmp_path / "run", source, names=names))
    got, expected = model.state_dict(), source.state_dict()
    assert all(torch.equal(got[k], v) for k, v in expected.items())
    assert len(lines) == 2 + len(model.config.timm_model_ids)


def test_prismatic_vlm_without_vision_backbone(tmp_path, tokenizer) -> None:
    source = perturb(make_model(tokenizer, seed=1), seed=3)
    model = make_model(tokenizer)
    before = snapshot(model)
    run = write_prismatic(tmp_path / "run", source, with_vision=False, image_resize_strategy="letterbox")
    lines = load_prismatic_vlm(model, run)
    assert "note: the VLM was trained with image_resize_strategy='letterbox'" in lines[-1]
    assert_unchanged(model, before, ("vision_backbone.",))
    got = model.state_dict()
    assert all(torch.equal(got[k], v) for k, v in source.state_dict().items() if not k.startswith("vision_backbone."))


def test_prismatic_vlm_wrong_inputs(tmp_path, tokenizer, tiny_vla_dir) -> None:
    model = make_model(tokenizer)
    other = write_prismatic(tmp_path / "other", model, vision_backbone_id="dinosiglip-vit-so-224px",
                            arch_specifier="no-align+gelu-mlp")
    with pytest.raises(ValueError, match=r"vision_backbone_id 'dinosiglip-vit-so-224px' \(VLM\) vs "
                                         r"'tiny-dinosiglip-vit' \(model\); projector 'gelu-mlp' \(VLM\) vs "
                                         r"'fused-gelu-mlp' \(model\)"):
        load_prismatic_vlm(model, other)
    run = write_prismatic(tmp_path / "run", model)
    with pytest.raises(ValueError, match="is a file; pass its run directory"):
        load_prismatic_vlm(model, run / "checkpoints" / "latest-checkpoint.pt")
    (tmp_path / "config_only").mkdir()
    (tmp_path / "config_only" / "config.json").write_text((run / "config.json").read_text())
    with pytest.raises(FileNotFoundError, match=r"missing \['checkpoints/latest-checkpoint.pt'\]"):
        load_prismatic_vlm(model, tmp_path / "config_only")
    with pytest.raises(ValueError, match="is an HF openvla checkpoint .*; pass it as --pretrained_checkpoint"):
        load_prismatic_vlm(model, tiny_vla_dir)
    llama_dir, _ = tiny_llama_dir(model, tmp_path / "llama")
    with pytest.raises(ValueError, match=r"--pretrained_vlm expects .* an HF Llama directory; pass it as --vla\.llm_weights"):
        load_prismatic_vlm(model, llama_dir)
    align = tmp_path / "align"
    write_prismatic(align, model)
    groups = torch.load(align / "checkpoints" / "latest-checkpoint.pt", weights_only=True)["model"]
    torch.save({"model": {"projector": groups["projector"]}}, align / "checkpoints" / "latest-checkpoint.pt")
    with pytest.raises(ValueError, match="align-stage checkpoint holds only the projector"):
        load_prismatic_vlm(model, align)


# === Entry point ===
def test_initialize_pretrained_combinations(tmp_path, tokenizer) -> None:
    model = make_model(tokenizer)
    source = perturb(make_model(tokenizer, seed=1), seed=3)
    with_vision = write_prismatic(tmp_path / "a", source)
    without_vision = write_prismatic(tmp_path / "b", source, with_vision=False)
    llama_dir, _ = tiny_llama_dir(model, tmp_path / "llama")
    dino, siglip = timm_vit(model, 0), timm_vit(model, 1)
    vision = [tmp_path / "dino.safetensors", tmp_path / "siglip.safetensors"]
    save_file(dino.state_dict(), vision[0])
    save_file(siglip.state_dict(), vision[1])
    before = snapshot(model)

    with pytest.raises(ValueError, match=r"pass --pretrained_vlm or --vla\.llm_weights, not both"):
        initialize_pretrained(model, llm_weights=llama_dir, pretrained_vlm=with_vision)
    with pytest.raises(ValueError, match="holds a vision backbone: pass --pretrained_vlm alone, or drop --vla.vision"):
        initialize_pretrained(model, vision_weights=vision, pretrained_vlm=with_vision)
    with pytest.raises(ValueError, match=r"got 1 path\(s\)"):
        initialize_pretrained(model, vision_weights=vision[:1], pretrained_vlm=without_vision)
    assert_unchanged(model, before, ("",))  # nothing loaded before the errors

    assert initialize_pretrained(model) == [
        "random init (no pretrained weights given): vision backbone, projector, language model"]
    lines = initialize_pretrained(model, llm_weights=llama_dir)
    assert lines[0].startswith("language model: ") and lines[-1].endswith(": vision backbone, projector")

    lines = initialize_pretrained(model, vision_weights=vision, pretrained_vlm=without_vision)
    assert not any(line.startswith("random init") for line in lines) and len(lines) == 4
    got, expected = model.state_dict(), source.state_dict()
    assert all(torch.equal(got[k], v) for k, v in expected.items() if not k.startswith("vision_backbone."))
    assert all(torch.equal(got["vision_backbone.featurizer." + ours(k)], v) for k, v in dino.state_dict().items())
