import pytest
import torch
from tiny_models import make_tiny_vla, random_image

from prismatic.vla.prompting import vla_prompt
from prismatic.training.optim import build_optimizer
from prismatic.training.stages import LoRAConfig, apply_stage, count_parameters


def one_step(model, processor, rng) -> None:
    batch = processor([vla_prompt("open the drawer"), vla_prompt("close it")], [random_image(rng), random_image(rng)])
    labels = batch["input_ids"].clone()
    labels[:, :5] = -100
    opt = build_optimizer(model, lr=1e-2, weight_decay=0.01)
    model(**batch, labels=labels).loss.backward()
    opt.step()


def expected_trainable(model, stage: str) -> set[str]:
    names = {n for n, _ in model.named_parameters()}
    last = len(model.language_model.model.layers) - 1
    last_layer = {n for n in names if n.startswith(f"language_model.model.layers.{last}.")} | {
        "language_model.model.norm.weight", "language_model.model.embed_tokens.weight", "language_model.lm_head.weight"}
    return {
        "full": names,
        "frozen-vision": {n for n in names if not n.startswith("vision_backbone.")},
        "last-layer": last_layer,
        "sandwich": last_layer | {n for n in names if n.startswith(("vision_backbone.", "projector."))},
    }[stage]


@pytest.mark.parametrize("stage", ["full", "frozen-vision", "last-layer", "sandwich"])
def test_stage_trains_exactly_its_parameters(stage: str, rng) -> None:
    model, processor = make_tiny_vla()
    model.train()
    apply_stage(model, stage)
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable == expected_trainable(model, stage)
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    one_step(model, processor, rng)
    for name, p in model.named_parameters():
        changed = not torch.equal(p, before[name])
        if name not in trainable:
            assert not changed, f"frozen {name} changed"
    # the used trainable weights did move (the unused last ViT block / final norms / MAP head get no gradient)
    assert not torch.equal(model.projector.fc1.weight, before["projector.fc1.weight"]) or stage == "last-layer"
    last = len(model.language_model.model.layers) - 1
    name = f"language_model.model.layers.{last}.mlp.down_proj.weight"
    assert not torch.equal(dict(model.named_parameters())[name], before[name])


def test_lora_wraps_every_linear_including_the_lm_head(rng) -> None:
    model, processor = make_tiny_vla()
    linears = [m for m in model.modules() if isinstance(m, torch.nn.Linear)]
    expected = sum(4 * (m.in_features + m.out_features) for m in linears)
    peft_model = apply_stage(model, "lora", LoRAConfig(rank=4))
    lora_a = [n for n, _ in peft_model.named_parameters() if "lora_A" in n]
    assert len(lora_a) == len(linears) and any("lm_head" in n for n in lora_a)
    total, trainable = count_parameters(peft_model)
    assert trainable == sum(p.numel() for n, p in peft_model.named_parameters() if "lora_" in n) == expected
    base_before = {n: p.detach().clone() for n, p in peft_model.named_parameters() if "lora_" not in n}
    one_step(peft_model, processor, rng)
    for n, p in peft_model.named_parameters():
        if "lora_" not in n:
            assert torch.equal(p, base_before[n]), n


def test_unknown_stage() -> None:
    with pytest.raises(ValueError, match="unknown training stage"):
        apply_stage(torch.nn.Linear(2, 2), "half")
