"""The model's side of ``policy_settings.json``: read by ``from_pretrained`` (and so by the Auto classes and
``load_checkpoint``), checked against ``config.json``, absent from released-layout checkpoints that never had it."""

from __future__ import annotations

import json

import pytest
from tiny_models import make_tiny_vla, tiny_norm_stats

from prismatic.models.checkpoint import load_checkpoint, save_checkpoint
from prismatic.vla.policy_settings import POLICY_SETTINGS_FILE, CameraSettings, PolicySettings


def test_a_checkpoint_without_the_file_stays_without_it(tiny_vla_dir, tmp_path) -> None:
    assert not (tiny_vla_dir / POLICY_SETTINGS_FILE).exists()
    model, processor = load_checkpoint(tiny_vla_dir)
    assert not model.has_policy_settings and processor.policy_settings is None
    # what config.json implies, with the release's defaults: one camera at the model's size, no crop, no default key
    assert model.policy_settings == PolicySettings(cameras=(CameraSettings("primary", (112, 112)),))
    out = save_checkpoint(model, processor, tmp_path / "again")
    assert not (out / POLICY_SETTINGS_FILE).exists()


def test_saved_settings_come_back_through_every_loader(tmp_path) -> None:
    import prismatic  # noqa: F401  (registers the Auto classes)
    from transformers import AutoModelForImageTextToText, AutoProcessor

    stats = {**tiny_norm_stats(7, "ds_a"), **tiny_norm_stats(7, "ds_b")}
    model, processor = make_tiny_vla(norm_stats=stats)
    settings = PolicySettings(center_crop=True, unnorm_key="ds_b")
    out = save_checkpoint(model, processor, tmp_path / "ckpt", policy_settings=settings)
    loaded, loaded_processor = load_checkpoint(out)
    assert loaded.policy_settings == settings and loaded_processor.policy_settings == settings
    assert loaded.get_unnorm_key(None) == "ds_b" and loaded.get_unnorm_key("ds_a") == "ds_a"
    assert AutoModelForImageTextToText.from_pretrained(out).policy_settings == settings
    assert AutoProcessor.from_pretrained(out).policy_settings == settings


def test_settings_that_contradict_config_json_are_refused_at_load(tmp_path) -> None:
    model, processor = make_tiny_vla()
    out = save_checkpoint(model, processor, tmp_path / "ckpt", policy_settings=PolicySettings())
    saved = json.loads((out / POLICY_SETTINGS_FILE).read_text())
    (out / POLICY_SETTINGS_FILE).write_text(json.dumps({**saved, "action_chunk": 8, "execute_steps": 4}))
    with pytest.raises(ValueError, match=r"action_chunk: policy_settings.json says 8, config.json says 1"):
        load_checkpoint(out)


def test_contradicting_settings_are_refused_before_anything_is_written(tmp_path) -> None:
    model, processor = make_tiny_vla()
    with pytest.raises(ValueError, match="number of cameras"):
        save_checkpoint(model, processor, tmp_path / "ckpt",
                        policy_settings=PolicySettings.from_dict({"cameras": [{"name": "primary"}, {"name": "wrist"}]}))
    assert not (tmp_path / "ckpt").exists()
