from prismatic.models.backbones.vision.featurizer import (
    VISION_BACKBONES,
    LayerScale,
    PrismaticVisionBackbone,
    ViTSpec,
    create_vit,
    get_vision_specs,
    vit_patch_features,
)

__all__ = [
    "VISION_BACKBONES",
    "LayerScale",
    "PrismaticVisionBackbone",
    "ViTSpec",
    "create_vit",
    "get_vision_specs",
    "vit_patch_features",
]
