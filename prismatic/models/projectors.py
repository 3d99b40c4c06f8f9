"""Projectors: map vision patch features into the LLM's embedding space (SPEC §1).

Parameter names (``fc1``, ``fc2``, ``fc3``) are those of the released checkpoints.
"""

from __future__ import annotations

import torch
import torch.nn as nn


class LinearProjector(nn.Module):
    """``linear``: one Linear(D -> H)."""

    def __init__(self, vision_dim: int, llm_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(vision_dim, llm_dim, bias=True)

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.fc1(patches)


class GELUMLPProjector(nn.Module):
    """``gelu-mlp``: Linear(D -> H), GELU, Linear(H -> H)."""

    def __init__(self, vision_dim: int, llm_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(vision_dim, llm_dim, bias=True)
        self.fc2 = nn.Linear(llm_dim, llm_dim, bias=True)
        self.act_fn1 = nn.GELU()

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act_fn1(self.fc1(patches)))


class FusedGELUMLPProjector(nn.Module):
    """``fused-gelu-mlp``: Linear(D -> 4D), GELU, Linear(4D -> H), GELU, Linear(H -> H); for fused backbones."""

    def __init__(self, fused_vision_dim: int, llm_dim: int) -> None:
        super().__init__()
        self.initial_projection_dim = fused_vision_dim * 4
        self.fc1 = nn.Linear(fused_vision_dim, self.initial_projection_dim, bias=True)
        self.fc2 = nn.Linear(self.initial_projection_dim, llm_dim, bias=True)
        self.fc3 = nn.Linear(llm_dim, llm_dim, bias=True)
        self.act_fn1 = nn.GELU()
        self.act_fn2 = nn.GELU()

    def forward(self, fused_patches: torch.Tensor) -> torch.Tensor:
        return self.fc3(self.act_fn2(self.fc2(self.act_fn1(self.fc1(fused_patches)))))


class ProprioProjector(nn.Module):
    """The robot state ``[B, P]`` (normalized) -> one LLM token ``[B, 1, H]``: Linear(P -> H), GELU, Linear(H -> H)."""

    def __init__(self, proprio_dim: int, llm_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(proprio_dim, llm_dim, bias=True)
        self.fc2 = nn.Linear(llm_dim, llm_dim, bias=True)
        self.act_fn1 = nn.GELU()

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act_fn1(self.fc1(proprio))).unsqueeze(1)


PROJECTORS: dict[str, type[nn.Module]] = {
    "linear": LinearProjector,
    "gelu-mlp": GELUMLPProjector,
    "fused-gelu-mlp": FusedGELUMLPProjector,
}


def build_projector(arch_specifier: str, vision_dim: int, llm_dim: int) -> nn.Module:
    """Projector from an arch specifier such as ``no-align+fused-gelu-mlp`` (the part after ``+`` names it)."""
    kind = arch_specifier.split("+")[-1]
    if kind not in PROJECTORS:
        raise ValueError(f"unknown projector in arch_specifier {arch_specifier!r}; known: {sorted(PROJECTORS)}")
    return PROJECTORS[kind](vision_dim, llm_dim)
