"""``policy_settings.json``: what a checkpoint needs to act, its defaults for released checkpoints, its checks."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from prismatic.vla.image_ops import center_crop
from prismatic.vla.policy_settings import POLICY_SETTINGS_FILE, CameraSettings, PolicySettings


def config(**fields) -> SimpleNamespace:
    return SimpleNamespace(**{"num_images_in_input": 1, "image_sizes": [224], "action_chunk": 1, "proprio_dim": 0,
                              "action_head": "tokens", **fields})


def test_a_released_config_gets_the_release_defaults() -> None:
    settings = PolicySettings.from_model_config(config())
    assert settings == PolicySettings()
    assert settings.camera_names == ["primary"] and not settings.center_crop and settings.execute_steps == 1
    assert settings.unnorm_key is None and settings.gripper == "absolute_open_1"
    oft = PolicySettings.from_model_config(config(num_images_in_input=2, action_chunk=8, proprio_dim=8,
                                                  action_head="l1"))
    assert oft.camera_names == ["primary", "wrist"] and oft.execute_steps == 8 and oft.proprio_dim == 8


def test_training_settings_and_the_file_round_trip(tmp_path) -> None:
    settings = PolicySettings.from_training(camera_views=("primary", "wrist"), image_size=224, image_aug=True,
                                            proprio_dim=4, action_head="tokens-parallel", action_chunk=8,
                                            execute_steps=4, dataset_names=["metaworld_mt"])
    assert settings.center_crop and settings.crop_area == 0.9 and settings.execute_steps == 4
    assert settings.unnorm_key == settings.proprio_key == "metaworld_mt"
    assert settings.cameras == (CameraSettings("primary", (224, 224)), CameraSettings("wrist", (224, 224)))
    path = settings.save(tmp_path)
    assert path.name == POLICY_SETTINGS_FILE
    assert json.loads(path.read_text())["cameras"] == [{"name": "primary", "resize": [224, 224], "recorded": None},
                                                       {"name": "wrist", "resize": [224, 224], "recorded": None}]
    assert PolicySettings.load(tmp_path) == settings
    assert PolicySettings.load(tmp_path / "nowhere") is None
    mixture = PolicySettings.from_training(camera_views=("primary",), image_size=224, image_aug=False, proprio_dim=0,
                                           action_head="tokens", action_chunk=1, execute_steps=None,
                                           dataset_names=["a", "b"])
    assert mixture.unnorm_key is None and mixture.proprio_key is None and mixture.execute_steps == 1


def test_the_recorded_frame_sizes_travel_in_the_file_and_an_older_file_has_none(tmp_path) -> None:
    """``cameras[].recorded``: the stored frames' size per view (what a simulator renders at), from training's data;
    a file from before the field (version 1) loads with None and keeps its version."""
    settings = PolicySettings.from_training(camera_views=("primary", "wrist"), image_size=112, image_aug=False,
                                            proprio_dim=8, action_head="tokens-parallel", action_chunk=8,
                                            execute_steps=4, dataset_names=["libero_object_scripted"],
                                            recorded={"primary": (128, 128), "wrist": None})
    assert settings.recorded_size() == settings.recorded_size("primary") == (128, 128)
    assert settings.recorded_size("wrist") is None and settings.recorded_size("secondary") is None
    settings.save(tmp_path)
    saved = json.loads((tmp_path / POLICY_SETTINGS_FILE).read_text())
    assert saved["cameras"][0] == {"name": "primary", "resize": [112, 112], "recorded": [128, 128]}
    assert saved["version"] == 2 and PolicySettings.load(tmp_path) == settings
    older = {**saved, "version": 1, "cameras": [{"name": c["name"], "resize": c["resize"]} for c in saved["cameras"]]}
    (tmp_path / POLICY_SETTINGS_FILE).write_text(json.dumps(older))
    loaded = PolicySettings.load(tmp_path)
    assert loaded.recorded_size() is None and loaded.version == 1 and loaded.cameras[0].resize == (112, 112)


def test_contradicting_the_model_config_names_both_values() -> None:
    settings = PolicySettings(action_chunk=8, execute_steps=4)
    with pytest.raises(ValueError, match=r"action_chunk: policy_settings.json says 8, config.json says 1"):
        settings.check_model_config(config())
    two_views = PolicySettings(cameras=(CameraSettings("primary"), CameraSettings("wrist")))
    with pytest.raises(ValueError, match=r"number of cameras: policy_settings.json says 2, config.json says 1"):
        two_views.check_model_config(config())
    with pytest.raises(ValueError, match=r"proprio_dim: policy_settings.json says 0, config.json says 8"):
        PolicySettings().check_model_config(config(proprio_dim=8))
    PolicySettings(action_chunk=8, execute_steps=4).check_model_config(config(action_chunk=8))


@pytest.mark.parametrize("fields, message", [
    ({"execute_steps": 9, "action_chunk": 8}, "execute_steps must be between 1 and action_chunk"),
    ({"execute_steps": 0}, "execute_steps must be between 1 and action_chunk"),
    ({"gripper": "inverted"}, "unknown gripper convention 'inverted'"),
    ({"crop_area": 1.5}, r"crop_area must lie in \(0, 1\]"),
    ({"cameras": ({"name": "front"},)}, "cameras must be distinct names"),
    ({"version": 99}, "newer than this code's"),
    ({"center_crp": True}, r"unknown fields \['center_crp'\]"),
])
def test_bad_settings_get_a_clear_error(fields, message) -> None:
    with pytest.raises(ValueError, match=message):
        PolicySettings.from_dict(fields)


def test_a_corrupt_file_says_how_to_fix_it(tmp_path) -> None:
    (tmp_path / POLICY_SETTINGS_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON.*re-export the checkpoint or delete the file"):
        PolicySettings.load(tmp_path)


def test_overrides_say_what_they_changed() -> None:
    saved = PolicySettings(center_crop=True, action_chunk=8, execute_steps=4)
    same, changed = saved.override(center_crop=None, execute_steps=4)
    assert same is saved and changed == {}
    now, changed = saved.override(center_crop=False, execute_steps=8)
    assert changed == {"center_crop": (True, False), "execute_steps": (4, 8)}
    assert not now.center_crop and now.execute_steps == 8
    with pytest.raises(ValueError, match="execute_steps must be between"):
        saved.override(execute_steps=9)


def test_the_inference_view_is_the_centre_crop_of_training_augmentation() -> None:
    image = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    np.testing.assert_array_equal(PolicySettings(center_crop=True).inference_view(image), center_crop(image, 0.9))
    np.testing.assert_array_equal(PolicySettings(center_crop=True, crop_area=0.5).inference_view(image),
                                  center_crop(image, 0.5))
    assert PolicySettings().inference_view(image) is image
