"""The evaluation policies: InProcessPolicy is the batched predict_action and, for a model with a wrist camera and
the robot state, says so and passes both on; RemotePolicy reads the inputs off /metadata and sends them per /act."""

import numpy as np
import pytest
import torch
from tiny_models import TINY_MODEL, make_tiny_vla, random_image, tiny_norm_stats

from prismatic.eval.policies import InProcessPolicy, RemotePolicy
from prismatic.vla.prompting import vla_prompt


def test_in_process_policy_is_batched_predict_action(rng) -> None:
    model, processor = make_tiny_vla(norm_stats=tiny_norm_stats(action_dim=4, key="metaworld_mt"))
    policy = InProcessPolicy(model, processor, unnorm_key="metaworld_mt")
    assert not policy.needs_wrist and not policy.needs_proprio
    images = [random_image(rng) for _ in range(3)]
    instructions = ["open the drawer", "reach the goal", "press the button from the top"]
    actions = policy.act_batch(images, instructions)
    assert actions.shape == (3, 4)
    for img, text, row in zip(images, instructions, actions):
        np.testing.assert_allclose(row, model.predict_action(**processor(vla_prompt(text), img), unnorm_key="metaworld_mt"))


def test_in_process_warm_up_runs_in_the_calling_thread(rng) -> None:
    """The harness predicts in its own thread; its warm-up must not start the server's batching thread, whose
    intra-op pool would run beside the caller's (a 2-core CI run once stalled in that pair)."""
    import threading

    model, processor = make_tiny_vla(norm_stats=tiny_norm_stats(action_dim=4, key="metaworld_mt"))
    policy = InProcessPolicy(model, processor, unnorm_key="metaworld_mt")
    before = {t.name for t in threading.enumerate()}
    assert policy.warmup() > 0
    assert policy.policy._worker is None and {t.name for t in threading.enumerate()} == before
    assert policy.act_batch([random_image(rng)], ["open the drawer"]).shape == (1, 4)


def _tiny_two_view_proprio_policy() -> InProcessPolicy:
    """A tiny l1-head model with ``num_images_in_input=2, proprio_dim=4`` and Meta-World-shaped statistics."""
    from prismatic.conf.models import ModelConfig
    from prismatic.models.materialize import build_processor, build_tokenizer, build_vla, vla_config

    stats = tiny_norm_stats(action_dim=4, key="metaworld_mt")
    stats["metaworld_mt"]["proprio"] = {"mean": [0.0] * 4, "std": [1.0] * 4, "min": [-1.0] * 4, "max": [1.0] * 4,
                                        "q01": [-0.5, 0.3, 0.0, 0.0], "q99": [0.5, 0.9, 0.3, 1.0]}
    model_cfg = ModelConfig.named(TINY_MODEL)
    tokenizer = build_tokenizer(model_cfg)
    config = vla_config(model_cfg, stats, tokenizer, action_head="l1", action_chunk=2, action_dim=4,
                        num_images_in_input=2, proprio_dim=4)
    torch.manual_seed(0)
    return InProcessPolicy(build_vla(config).eval(), build_processor(config, tokenizer), unnorm_key="metaworld_mt")


def test_a_two_view_proprio_model_gets_the_wrist_frames_and_states(rng) -> None:
    policy = _tiny_two_view_proprio_policy()
    assert policy.needs_wrist and policy.needs_proprio
    images, wrists = [random_image(rng) for _ in range(2)], [random_image(rng) for _ in range(2)]
    states = np.array([[0.0, 0.6, 0.2, 1.0], [0.1, 0.7, 0.1, 0.0]], np.float32)
    texts = ["open the drawer", "open the drawer"]
    actions = policy.act_batch(images, texts, wrist_images=wrists, proprios=states)
    assert actions.shape == (2, 2, 4) and np.isfinite(actions).all()
    assert not np.allclose(actions, policy.act_batch(images, texts, wrist_images=images, proprios=states))
    assert not np.allclose(actions, policy.act_batch(images, texts, wrist_images=wrists, proprios=states[::-1]))


def test_the_tiny_two_view_proprio_model_runs_in_the_harness() -> None:
    """End to end: the harness renders the wrist view for it and passes the state; its 2-action chunks execute."""
    pytest.importorskip("metaworld")
    from prismatic.eval.metaworld.evaluate import evaluate

    result = evaluate(_tiny_two_view_proprio_policy(), ["reach-v3"], episodes_per_task=1, max_steps=4,
                      n_parallel_envs=1, progress=False)
    assert result["tasks"]["reach-v3"]["episodes"] == 1 and result["tasks"]["reach-v3"]["mean_episode_length"] == 4


class _FakeClient:
    def __init__(self, inputs: dict | None) -> None:
        self.inputs, self.acts = inputs, []

    def metadata(self) -> dict:
        return {} if self.inputs is None else {"inputs": self.inputs}

    def act(self, image, instruction, unnorm_key=None, image_wrist=None, proprio=None) -> np.ndarray:
        self.acts.append((image_wrist, proprio))
        return np.zeros(4)

    def close(self) -> None:
        pass


def test_remote_policy_reads_the_inputs_off_metadata_and_sends_them(rng) -> None:
    policy = RemotePolicy("http://127.0.0.1:1", unnorm_key="metaworld_mt")
    policy.client = _FakeClient({"image": "", "instruction": "", "image_wrist": "", "proprio": ""})
    assert policy.needs_wrist and policy.needs_proprio
    images, wrists = [random_image(rng, 8) for _ in range(2)], [random_image(rng, 8) for _ in range(2)]
    actions = policy.act_batch(images, ["a", "b"], wrist_images=wrists, proprios=np.ones((2, 4)))
    assert actions.shape == (2, 4) and len(policy.client.acts) == 2
    assert {id(w) for w, _ in policy.client.acts} == {id(w) for w in wrists}
    policy.close()

    released = RemotePolicy("http://127.0.0.1:1")
    released.client = _FakeClient(None)  # a server whose /metadata lists no inputs: image and instruction only
    assert not released.needs_wrist and not released.needs_proprio
    released.act_batch(images, ["a", "b"])
    assert released.client.acts == [(None, None), (None, None)]
    released.close()


def test_remote_policy_of_a_server_without_metadata_wants_image_and_text_and_has_no_settings() -> None:
    """The released server has no ``/metadata`` (404): the inputs default to image + instruction, no settings, and
    the route is asked once; any other refusal is the caller's to see."""
    from prismatic.serving.client import PolicyServerError

    calls = []

    def missing():
        calls.append(1)
        raise PolicyServerError(404, "not found", "http://127.0.0.1:1/metadata")

    released = RemotePolicy("http://127.0.0.1:1")
    released.client.metadata = missing
    assert not released.needs_wrist and released.settings is None and released.execute_steps is None
    assert len(calls) == 1
    released.close()

    locked = RemotePolicy("http://127.0.0.1:1")
    locked.client.metadata = lambda: (_ for _ in ()).throw(PolicyServerError(401, "bad key", "http://x/metadata"))
    with pytest.raises(PolicyServerError, match="401"):
        locked.inputs
    locked.close()
