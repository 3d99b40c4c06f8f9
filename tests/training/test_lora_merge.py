"""scripts/merge_lora.py / prismatic.training.lora_merge: a peft adapter merged onto its base acts exactly like the
unmerged adapter model, keeps the adapter's dataset statistics, and every way of merging onto the wrong thing fails
with an error that names the fix."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from tiny_models import random_image, tiny_norm_stats

from prismatic.models.checkpoint import load_checkpoint
from prismatic.training.lora_merge import merge_lora
from prismatic.training.stages import LoRAConfig, apply_stage
from prismatic.vla.prompting import vla_prompt
from repo_scripts import REPO

# peft warns of what the tests provoke: our LoRA targets the LM head (saved whole, an "embedding layer" to peft), and
# a mismatched adapter's keys (which merge_lora turns into an error)
pytestmark = [pytest.mark.filterwarnings("ignore:Setting `save_embedding_layers` to `True`"),
              pytest.mark.filterwarnings("ignore:Found (unexpected|missing) adapter keys")]

INSTRUCTIONS = ("open the drawer", "press the button", "pick up the red block")
ADAPTER_STATS = tiny_norm_stats(key="finetune_ds")  # the base's values under another key


@pytest.fixture(scope="module")
def inputs(tiny_vla):
    _, processor = tiny_vla
    rng = np.random.default_rng(7)
    return [processor(vla_prompt(text), random_image(rng)) for text in INSTRUCTIONS]


def action_tokens(model, batch) -> np.ndarray:
    return model.greedy_action_tokens(batch["input_ids"], batch["attention_mask"],
                                      batch["pixel_values"].to(model.vision_dtype), n_tokens=7).numpy()


@pytest.fixture(scope="module")
def adapter(tiny_vla_dir, tmp_path_factory, inputs):
    """(adapter_dir, greedy action tokens and predict_action actions of the unmerged adapter model), with non-zero
    random LoRA B weights (zero B, peft's init, would make the merge a no-op)."""
    base, _ = load_checkpoint(tiny_vla_dir)
    base_tokens = [action_tokens(base, b) for b in inputs]
    peft_model = apply_stage(base, "lora", LoRAConfig(rank=4))
    torch.manual_seed(1)
    with torch.no_grad():
        n = 0
        for name, p in peft_model.named_parameters():
            if "lora_B" in name:
                p.normal_(0.0, 0.05)
                n += 1
    assert n > 0
    peft_model.eval()
    tokens = [action_tokens(peft_model, b) for b in inputs]
    assert any((t != b).any() for t, b in zip(tokens, base_tokens)), "the adapter must change the actions"
    actions = [peft_model.predict_action(**b, unnorm_key="tiny_ds") for b in inputs]
    out = tmp_path_factory.mktemp("adapter") / "adapter"
    peft_model.save_pretrained(out)
    (out / "dataset_statistics.json").write_text(json.dumps(ADAPTER_STATS))
    assert json.loads((out / "adapter_config.json").read_text())["base_model_name_or_path"] == str(tiny_vla_dir)
    return out, tokens, actions


@pytest.fixture(scope="module")
def merged_fp32(adapter, tiny_vla_dir, tmp_path_factory):
    return merge_lora(adapter[0], tmp_path_factory.mktemp("merged") / "fp32", dtype="fp32", base=tiny_vla_dir)


def weight_names(ckpt) -> set[str]:
    index = ckpt / "model.safetensors.index.json"
    if index.is_file():
        return set(json.loads(index.read_text())["weight_map"])
    return set(load_file(ckpt / "model.safetensors"))


def test_fp32_merge_gives_the_adapter_models_action_tokens(adapter, merged_fp32, tiny_vla_dir, inputs) -> None:
    _, tokens, actions = adapter
    model, _ = load_checkpoint(merged_fp32)
    assert {p.dtype for p in model.parameters()} == {torch.float32}
    for batch, expected_tokens, expected_action in zip(inputs, tokens, actions):
        np.testing.assert_array_equal(action_tokens(model, batch), expected_tokens)
        np.testing.assert_array_equal(model.predict_action(**batch, unnorm_key="finetune_ds"), expected_action)
    names = weight_names(merged_fp32)
    assert not [n for n in names if "lora" in n or "base_layer" in n]
    assert names == weight_names(tiny_vla_dir)
    assert not (merged_fp32 / "adapter_config.json").exists()


def test_the_adapters_dataset_statistics_win_over_the_bases(merged_fp32) -> None:
    assert json.loads((merged_fp32 / "dataset_statistics.json").read_text()) == ADAPTER_STATS
    assert json.loads((merged_fp32 / "config.json").read_text())["norm_stats"] == ADAPTER_STATS
    for name in ("preprocessor_config.json", "tokenizer_config.json", "tokenizer.model"):
        assert (merged_fp32 / name).is_file(), name


def test_bf16_merge_onto_the_adapters_named_base_loads_as_bf16_and_acts_within_a_bin(
        adapter, merged_fp32, tmp_path, inputs) -> None:
    from transformers import AutoModelForImageTextToText

    import prismatic  # noqa: F401  (registers the Auto classes)

    adapter_dir = tmp_path / "adapter"
    shutil.copytree(adapter[0], adapter_dir)
    (adapter_dir / "dataset_statistics.json").unlink()  # the base's statistics are kept
    out = merge_lora(adapter_dir, tmp_path / "bf16")  # bf16 and base_model_name_or_path by default
    model = AutoModelForImageTextToText.from_pretrained(out)
    assert {p.dtype for p in model.parameters()} == {torch.bfloat16}
    assert set(model.norm_stats) == {"tiny_ds"}
    fp32, _ = load_checkpoint(merged_fp32)
    reference = fp32.state_dict()
    for name, tensor in model.state_dict().items():  # the fp32 merge rounded to bf16 (two roundings at most)
        torch.testing.assert_close(tensor.float(), reference[name], rtol=2**-7, atol=1e-3, msg=name)
    for batch in inputs:
        diff = np.abs(action_tokens(model, batch).astype(int) - action_tokens(fp32, batch).astype(int))
        assert diff.max() <= 2, diff


def test_a_folder_that_is_neither_a_run_nor_an_adapter(tmp_path, tiny_vla_dir) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(FileNotFoundError, match="neither a training run directory .* nor a peft adapter folder"):
        merge_lora(tmp_path, tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="full model checkpoint: there is no adapter"):
        merge_lora(tiny_vla_dir, tmp_path / "out")


def test_an_adapter_whose_base_cannot_be_found(adapter, tmp_path) -> None:
    adapter_dir = tmp_path / "adapter"
    shutil.copytree(adapter[0], adapter_dir)
    cfg = json.loads((adapter_dir / "adapter_config.json").read_text())
    cfg["base_model_name_or_path"] = "openvla/openvla-7b"  # what the reference fine-tuning script records
    (adapter_dir / "adapter_config.json").write_text(json.dumps(cfg))
    with pytest.raises(FileNotFoundError, match="'openvla/openvla-7b' .* is not a local directory.*--base DIR"):
        merge_lora(adapter_dir, tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="cannot find the adapter's base.*pass --base"):
        merge_lora(adapter_dir, tmp_path / "out", base=tmp_path / "nowhere")


def test_an_adapter_that_does_not_fit_the_base(adapter, tiny_vla_dir, tmp_path) -> None:
    adapter_dir = tmp_path / "adapter"
    shutil.copytree(adapter[0], adapter_dir)
    cfg = json.loads((adapter_dir / "adapter_config.json").read_text())
    (adapter_dir / "adapter_config.json").write_text(json.dumps({**cfg, "target_modules": ["query_key_value", "dense_h_to_4h"]}))
    with pytest.raises(ValueError, match=r"does not fit the base .*target_modules .* are not modules of that model"):
        merge_lora(adapter_dir, tmp_path / "out", base=tiny_vla_dir)
    # peft only fails when no target module matches; a partly matching adapter would silently drop weights
    (adapter_dir / "adapter_config.json").write_text(json.dumps({**cfg, "target_modules": ["language_model.lm_head"]}))
    with pytest.raises(ValueError, match=r"does not fit the base .*adapter weights have no module in the base"):
        merge_lora(adapter_dir, tmp_path / "out", base=tiny_vla_dir)
    (adapter_dir / "adapter_config.json").write_text(json.dumps(cfg))
    weights = load_file(adapter_dir / "adapter_model.safetensors")
    save_file({k: v for k, v in weights.items() if "lm_head" not in k}, adapter_dir / "adapter_model.safetensors")
    with pytest.raises(ValueError, match=r"does not fit the base .*adapted modules have no weights in the adapter"):
        merge_lora(adapter_dir, tmp_path / "out", base=tiny_vla_dir)
    assert not (tmp_path / "out").exists()


def test_an_existing_output_needs_overwrite(adapter, merged_fp32, tiny_vla_dir) -> None:
    before = (merged_fp32 / "config.json").read_text()
    with pytest.raises(FileExistsError, match="exists; pass --overwrite"):
        merge_lora(adapter[0], merged_fp32, dtype="fp32", base=tiny_vla_dir)
    assert (merged_fp32 / "config.json").read_text() == before
    with pytest.raises(ValueError, match="would replace .* which the merge reads"):
        merge_lora(adapter[0], tiny_vla_dir, base=tiny_vla_dir, overwrite=True)
    with pytest.raises(ValueError, match="unknown merge dtype 'fp16'"):
        merge_lora(adapter[0], merged_fp32.parent / "fp16", dtype="fp16", base=tiny_vla_dir)


def test_a_run_directory_goes_to_export_run(tmp_path) -> None:
    (tmp_path / "run_config.json").write_text(json.dumps({"vla": {"vla_id": "tiny+lora-tiny-bridge"}}))
    with pytest.raises(FileNotFoundError, match="has no complete checkpoint under checkpoints/"):
        merge_lora(tmp_path, tmp_path.parent / f"{tmp_path.name}-out")
    with pytest.raises(ValueError, match="training run directory: .* drop --base"):
        merge_lora(tmp_path, tmp_path.parent / f"{tmp_path.name}-out", base=tmp_path)


def test_the_script_answers_help() -> None:
    done = subprocess.run([sys.executable, "scripts/merge_lora.py", "--help"], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "--base" in done.stdout and "--dtype" in done.stdout
