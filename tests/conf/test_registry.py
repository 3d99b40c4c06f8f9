"""Named-config lookup: each registry resolves its own names and rejects unknown ones with the known list."""

from __future__ import annotations

import re

import pytest

from prismatic.conf.models import ModelConfig
from prismatic.conf.vla import VLAConfig


def test_each_registry_builds_its_own_configs() -> None:
    model = ModelConfig.named("prism-dinosiglip-224px+7b")
    assert isinstance(model, ModelConfig) and model.vision_backbone_id == "dinosiglip-vit-so-224px"
    vla = VLAConfig.named("tiny+mx-metaworld")
    assert isinstance(vla, VLAConfig) and vla.data_mix == "metaworld_mt"
    assert vla.base_vlm in ModelConfig.get_known_choices()
    assert not set(ModelConfig.get_known_choices()) & set(VLAConfig.get_known_choices())


@pytest.mark.parametrize(("registry", "kind", "known"), [(ModelConfig, "model config", "tiny-dinosiglip+tiny-llama"),
                                                          (VLAConfig, "VLA experiment", "tiny+mx-tiny-bridge")])
def test_unknown_name_lists_the_registered_ones(registry: type, kind: str, known: str) -> None:
    with pytest.raises(ValueError, match=rf"unknown {kind} 'no-such-thing'; registered: \[.*'{re.escape(known)}'"):
        registry.named("no-such-thing")
