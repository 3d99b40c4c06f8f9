import numpy as np
from tiny_models import make_tiny_vla, random_image, tiny_norm_stats

from prismatic.eval.policies import InProcessPolicy
from prismatic.vla.prompting import vla_prompt


def test_in_process_policy_is_batched_predict_action(rng) -> None:
    model, processor = make_tiny_vla(norm_stats=tiny_norm_stats(action_dim=4, key="metaworld_mt"))
    policy = InProcessPolicy(model, processor, unnorm_key="metaworld_mt")
    images = [random_image(rng) for _ in range(3)]
    instructions = ["open the drawer", "reach the goal", "press the button from the top"]
    actions = policy.act_batch(images, instructions)
    assert actions.shape == (3, 4)
    for img, text, row in zip(images, instructions, actions):
        np.testing.assert_allclose(row, model.predict_action(**processor(vla_prompt(text), img), unnorm_key="metaworld_mt"))
