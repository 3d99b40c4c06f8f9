"""One raw observation, two paths: the training pipeline (tf.data + ``RLDSBatchTransform``, augmentation off) and
inference (``serving.Policy`` -> processor -> ``predict_action``) hand the model identical ``pixel_values``,
prompt ids and normalized state, with one camera and with two."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from rlds_test_helpers import MIX_CONFIG, identity, mix_episode

from prismatic.conf.models import ModelConfig
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.serving.policy import Policy
from prismatic.vla.datasets import RLDSBatchTransform, RLDSDataset
from prismatic.vla.datasets.oxe.registry import register_dataset
from prismatic.vla.datasets.rlds.writer import write_rlds_dataset

SIZE = 112  # the tiny model's input size, so the pipeline's resize keeps the stored frames
NAME = "parity_mix"


def episode(index: int) -> dict:
    ep = mix_episode(NAME, index, size=SIZE)
    obs = ep["steps"]["observation"]
    rng = np.random.default_rng(index)
    obs["image"] = rng.integers(0, 256, obs["image"].shape, dtype=np.uint8)  # texture, so resizes would show
    obs["wrist_image"] = rng.integers(0, 256, obs["image"].shape, dtype=np.uint8)
    return ep


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("parity")
    write_rlds_dataset([episode(i) for i in range(3)], out, NAME, progress=False)
    register_dataset(NAME, {**MIX_CONFIG, "image_obs_keys": {"primary": "image", "secondary": None,
                                                             "wrist": "wrist_image"}}, identity, overwrite=True)
    return out


def tiny_model(stats: dict, views: int):
    model_cfg = ModelConfig.named("tiny-dinosiglip+tiny-llama")
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, stats, tokenizer, num_images_in_input=views, proprio_dim=2)
    torch.manual_seed(0)
    return build_vla(config).eval(), build_processor(config, tokenizer)


def raw_step(frame: np.ndarray) -> tuple[np.ndarray, str]:
    """The stored (raw state, instruction) of the step whose primary frame the pipeline turned into ``frame`` (its
    lanczos resize to the same size moves pixels by a grey level or so, so the nearest stored frame)."""
    steps = [(ep["steps"], t) for ep in map(episode, range(3)) for t in range(len(ep["steps"]["action"]))]
    diffs = [np.abs(s["observation"]["image"][t].astype(int) - frame).mean() for s, t in steps]
    best, t = steps[int(np.argmin(diffs))]
    assert min(diffs) < 2.0, min(diffs)
    return best["observation"]["state"][t], best["language_instruction"][t]


@pytest.mark.parametrize("cameras", [("primary",), ("primary", "wrist")])
def test_training_and_inference_give_the_model_the_same_inputs(data_dir, cameras) -> None:
    raw = RLDSDataset(data_dir, NAME, batch_transform=None, resize_resolution=SIZE, shuffle_buffer_size=10,
                      train=True, camera_views=cameras, traj_read_threads=1, traj_transform_threads=1,
                      frame_transform_threads=1)
    model, processor = tiny_model(raw.dataset_statistics, len(cameras))
    transform = RLDSBatchTransform(model.action_tokenizer, processor.tokenizer, processor.image_processor.transform,
                                   image_keys=[f"image_{c}" for c in cameras], use_proprio=True)
    seen: list[dict] = []
    model.register_forward_pre_hook(lambda _, args, kwargs: seen.append(kwargs), with_kwargs=True)
    policy = Policy(model, processor)
    for sample in itertools.islice(raw, 4):  # augmentation is off (image_aug defaults to False)
        train = transform(sample)
        # the frames as the pipeline decoded and resized them (the camera's ``resize`` in the policy settings), the
        # state raw: inference normalizes it with the statistics training used
        primary, wrist = (sample["observation"].get(f"image_{c}", [None])[-1] for c in ("primary", "wrist"))
        state, instruction = raw_step(primary)  # the last frame of the history window is the current one
        seen.clear()
        policy.predict([primary], [instruction], wrist_images=[wrist] if len(cameras) > 1 else None,
                       proprios=[state])
        first = seen[0]  # the first forward of greedy decoding: the whole prompt
        prompt = train["input_ids"][: len(train["input_ids"]) - model.get_action_dim() - 1]  # prompt + "▁"
        torch.testing.assert_close(first["pixel_values"][0], train["pixel_values"], rtol=0, atol=0)
        assert first["input_ids"][0].tolist() == prompt.tolist()
        # tf.data normalizes in float32, inference in float64 then rounds: 5e-9 apart at most here
        torch.testing.assert_close(first["proprio"][0], train["proprio"], rtol=0, atol=1e-6)
