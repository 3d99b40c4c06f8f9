"""A wrist camera and the robot state through the serving stack: ``/metadata`` names the inputs, ``/act`` takes
``image_wrist`` and ``proprio``, uses them, and answers a 422 that says what was expected when they are missing,
superfluous or of the wrong shape; the server keeps serving."""

from __future__ import annotations

import json_numpy
import numpy as np
import pytest
import torch

from prismatic.conf.models import ModelConfig
from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config
from prismatic.serving.policy import Policy
from tiny_models import TINY_MODEL, random_image, tiny_norm_stats

pytest.importorskip("fastapi")
PROPRIO = 8  # tiny_norm_stats' proprio entry


@pytest.fixture(scope="module")
def client():
    from fastapi.testclient import TestClient

    from prismatic.serving.app import create_app

    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    stats = tiny_norm_stats(7)
    stats["tiny_ds"]["proprio"].update(q01=[-1.0] * PROPRIO, q99=[1.0] * PROPRIO, max=[1.0] * PROPRIO)
    config = vla_config(model_cfg, stats, tokenizer, action_head="l1", action_chunk=2, action_dim=7,
                        num_images_in_input=2, proprio_dim=PROPRIO)
    torch.manual_seed(0)
    policy = Policy(build_vla(config).eval(), build_processor(config, tokenizer))
    return TestClient(create_app(policy))


def post(client, **payload):
    return client.post("/act", content=json_numpy.dumps({"instruction": "open the drawer", **payload}))


def test_metadata_names_the_inputs(client) -> None:
    meta = client.get("/metadata").json()
    assert set(meta["inputs"]) == {"image", "instruction", "image_wrist", "proprio"}
    assert meta["num_images_in_input"] == 2 and meta["proprio_dim"] == PROPRIO
    assert "image_wrist" in meta["act_request"] and "proprio" in meta["act_request"]


def test_act_uses_the_wrist_image_and_the_state(client, rng) -> None:
    image, wrist = random_image(rng, 64), random_image(rng, 64)
    state = np.linspace(-0.5, 0.5, PROPRIO)
    base = np.asarray(post(client, image=image, image_wrist=wrist, proprio=state.tolist()).json())
    assert base.shape == (2, 7)
    other_wrist = np.asarray(post(client, image=image, image_wrist=random_image(rng, 64), proprio=state.tolist()).json())
    other_state = np.asarray(post(client, image=image, image_wrist=wrist, proprio=(state + 0.3).tolist()).json())
    assert np.abs(base - other_wrist).max() > 1e-6 and np.abs(base - other_state).max() > 1e-6


@pytest.mark.parametrize("payload, message", [
    ({"proprio": [0.0] * PROPRIO}, "send image_wrist"),
    ({"with_wrist": True}, "send proprio"),
    ({"with_wrist": True, "proprio": [0.0] * 3}, rf"proprio must have shape \({PROPRIO},\)"),
    ({"with_wrist": True, "proprio": "abc"}, "proprio must be"),
    ({"image_wrist": np.zeros((8, 8, 4), np.uint8), "proprio": [0.0] * PROPRIO}, "'image_wrist'.*3 channels"),
])
def test_wrong_inputs_get_a_422_that_names_the_problem(client, rng, payload, message) -> None:
    payload = dict(payload)
    if payload.pop("with_wrist", False):
        payload["image_wrist"] = random_image(rng, 32)
    reply = post(client, image=random_image(rng, 32), **payload)
    assert reply.status_code == 422, reply.text
    assert __import__("re").search(message, reply.json()["error"]), reply.json()["error"]
    ok = post(client, image=random_image(rng, 32), image_wrist=random_image(rng, 32), proprio=[0.0] * PROPRIO)
    assert ok.status_code == 200  # the server keeps serving


def test_the_client_sends_wrist_and_state(client, rng) -> None:
    from prismatic.serving.client import PolicyClient

    class Session:  # routes PolicyClient's requests into the in-process app
        def request(self, method, url, data=None, headers=None, timeout=None):
            path = url.split("testserver", 1)[-1]
            return client.request(method, path, content=data, headers=headers)

        def close(self):
            pass

    robot = PolicyClient("http://testserver", session=Session())
    image, wrist, state = random_image(rng, 64), random_image(rng, 64), np.zeros(PROPRIO)
    action = robot.act(image, "open the drawer", image_wrist=wrist, proprio=state)
    want = np.asarray(post(client, image=image, image_wrist=wrist, proprio=state.tolist()).json())
    np.testing.assert_allclose(action, want)
    with pytest.raises(ValueError, match="image_wrist must be a uint8"):
        robot.act(image, "x", image_wrist=np.zeros((4, 4)), proprio=state)


def test_a_single_view_model_refuses_extra_inputs(rng) -> None:
    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, tiny_norm_stats(7), tokenizer)
    policy = Policy(build_vla(config).eval(), build_processor(config, tokenizer))
    assert set(policy.inputs) == {"image", "instruction"}
    with pytest.raises(ValueError, match="takes no wrist camera"):
        policy.check_inputs(image_wrist=random_image(rng, 8))
    with pytest.raises(ValueError, match="takes no robot state"):
        policy.check_inputs(proprio=[0.0])
