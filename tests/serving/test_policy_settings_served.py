"""A checkpoint's policy settings reach the server with no flags: a tiny model trained with image augmentation,
exported by the trainer and served by ``deploy.py``'s app applies the centre crop, and ``--center_crop false``
overrides it and says so."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import json_numpy
import numpy as np
import pytest
from tiny_models import random_image

from prismatic.conf.vla import VLAConfig
from prismatic.models.checkpoint import load_checkpoint
from prismatic.serving.deploy import build_app, parse_config
from prismatic.training.train import TrainConfig, train
from prismatic.vla.image_ops import DEFAULT_CROP_AREA, center_crop
from prismatic.vla.policy_settings import POLICY_SETTINGS_FILE
from prismatic.vla.prompting import vla_prompt
from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

INSTRUCTION = "move the red square to the top left"


@pytest.fixture(scope="module")
def augmented_export(tmp_path_factory) -> Path:
    """Two training steps with image augmentation and 2-step chunks (1 executed), exported as the trainer does."""
    root = tmp_path_factory.mktemp("aug")
    write_tiny_datasets(root / "data", episodes=4, steps=6, size=64, seed=0)
    vla = dataclasses.replace(VLAConfig.named("tiny+mx-tiny-bridge"), image_aug=True, max_steps=2, action_chunk=2,
                              execute_steps=1)
    run_dir = train(TrainConfig(vla=vla, data_root_dir=root / "data", run_root_dir=root / "runs", run_id="aug",
                                wandb=False, data_threads=1, save_interval=1000))
    return run_dir / "hf"


def served_pixels(app, image: np.ndarray) -> np.ndarray:
    """The ``pixel_values`` that one ``POST /act`` of ``image`` hands the served model."""
    from fastapi.testclient import TestClient

    seen = []
    model = app.state.policy.model
    hook = model.register_forward_pre_hook(lambda _, args, kwargs: seen.append(kwargs["pixel_values"].clone()),
                                           with_kwargs=True)
    try:
        reply = TestClient(app).post("/act", content=json_numpy.dumps({"image": image, "instruction": INSTRUCTION}),
                                     headers={"Content-Type": "application/json"})
    finally:
        hook.remove()
    assert reply.status_code == 200, reply.text
    assert np.asarray(reply.json()).shape == (2, 7)
    return seen[0].numpy()


def bare_pixels(checkpoint: Path, image: np.ndarray) -> np.ndarray:
    """``pixel_values`` of ``image`` exactly as given (a processor without policy settings)."""
    _, processor = load_checkpoint(checkpoint)
    processor.policy_settings = None
    return processor(vla_prompt(INSTRUCTION), image)["pixel_values"].numpy()


def test_the_export_carries_what_training_knew(augmented_export) -> None:
    saved = json.loads((augmented_export / POLICY_SETTINGS_FILE).read_text())
    assert saved["center_crop"] is True and saved["crop_area"] == DEFAULT_CROP_AREA
    assert saved["action_chunk"] == 2 and saved["execute_steps"] == 1 and saved["unnorm_key"] == "bridge_orig"
    assert [c["name"] for c in saved["cameras"]] == ["primary"] and saved["gripper"] == "absolute_open_1"
    assert saved["cameras"][0]["recorded"] == [64, 64]  # the tiny bridge's stored frames, read off its features
    # the run directory holds the same settings from the first step on
    assert json.loads((augmented_export.parent / POLICY_SETTINGS_FILE).read_text()) == saved


def test_served_with_no_flags_the_model_is_centre_cropped(augmented_export) -> None:
    from fastapi.testclient import TestClient

    image = random_image(np.random.default_rng(3), 96)
    app = build_app(parse_config(["--openvla_path", str(augmented_export), "--warmup", "false"]))
    meta = TestClient(app).get("/metadata").json()
    assert meta["center_crop"] is True and meta["execute_steps"] == 1 and meta["action_chunk"] == 2
    assert meta["policy_settings"]["center_crop"] is True
    np.testing.assert_array_equal(served_pixels(app, image),
                                  bare_pixels(augmented_export, center_crop(image, DEFAULT_CROP_AREA)))


def test_a_flag_overrides_the_checkpoint_and_the_log_says_so(augmented_export, caplog) -> None:
    from fastapi.testclient import TestClient

    image = random_image(np.random.default_rng(3), 96)
    with caplog.at_level(logging.INFO):
        app = build_app(parse_config(["--openvla_path", str(augmented_export), "--center_crop", "false",
                                      "--execute_steps", "2", "--warmup", "false"]))
    assert "policy setting center_crop: False (the checkpoint's True, overridden)" in caplog.text
    assert "policy setting execute_steps: 2 (the checkpoint's 1, overridden)" in caplog.text
    meta = TestClient(app).get("/metadata").json()
    assert meta["center_crop"] is False and meta["execute_steps"] == 2
    np.testing.assert_array_equal(served_pixels(app, image), bare_pixels(augmented_export, image))


def test_in_process_predict_action_reads_the_settings_too(augmented_export) -> None:
    """The model card's path: ``processor(prompt, image)`` on the loaded checkpoint crops by itself, and
    ``predict_action`` un-normalizes with the run's dataset when no ``unnorm_key`` is named."""
    model, processor = load_checkpoint(augmented_export)
    image = random_image(np.random.default_rng(3), 96)
    inputs = processor(vla_prompt(INSTRUCTION), image)
    np.testing.assert_array_equal(inputs["pixel_values"].numpy(),
                                  bare_pixels(augmented_export, center_crop(image, DEFAULT_CROP_AREA)))
    model.norm_stats = {**model.norm_stats, "other": model.norm_stats["bridge_orig"]}  # two keys: a default is needed
    np.testing.assert_array_equal(model.predict_action(**inputs), model.predict_action(**inputs,
                                                                                       unnorm_key="bridge_orig"))
