"""The multimodal sequence layout (SPEC §1): the observation block (patches, state token) spliced into the text
after each row's BOS, which is index 0 for right-padded training batches and follows the left padding in batched
inference, so a row's sequence, positions and result do not depend on what else is in the batch."""

from __future__ import annotations

import torch


def splice_patches(text: torch.Tensor, patches: torch.Tensor, insert_after: torch.Tensor) -> torch.Tensor:
    """Insert ``patches`` [B, P, ...] into ``text`` [B, L, ...] after position ``insert_after[b]`` of each row."""
    batch, length = text.shape[:2]
    n_patches = patches.shape[1]
    j = torch.arange(length + n_patches, device=text.device).unsqueeze(0)
    k = insert_after.unsqueeze(1)
    is_patch = (j > k) & (j <= k + n_patches)
    text_idx = torch.where(j <= k, j, j - n_patches).clamp(0, length - 1)
    patch_idx = (j - k - 1).clamp(0, n_patches - 1)
    extra = text.shape[2:]

    def gather(src: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        return torch.gather(src, 1, idx.view(batch, -1, *([1] * len(extra))).expand(-1, -1, *extra))

    picked_text, picked_patches = gather(text, text_idx), gather(patches, patch_idx)
    return torch.where(is_patch.view(batch, -1, *([1] * len(extra))), picked_patches, picked_text)


def first_attended_index(attention_mask: torch.Tensor | None, batch: int, device: torch.device) -> torch.Tensor:
    """Where BOS sits in each row: after any left padding."""
    if attention_mask is None:
        return torch.zeros(batch, dtype=torch.long, device=device)
    return attention_mask.long().argmax(dim=1)
