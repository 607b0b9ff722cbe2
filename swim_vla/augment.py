"""Random image shifts (DrQ / Diffusion Policy style) that move the image-space labels with the image.

A shift of (dx, dy) pixels moves every pixel by that much (edges replicated), so the VSP anchors
and the grounding target, in normalised image coordinates, move by (dx / W, dy / H): the labels stay
true to the shifted frame. Why shifts: the twin's and a real camera's pose differ from the nominal
one by about a centimetre (docs/twin.md), ~4 px in the 256-px view.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F


def random_shift(images: torch.Tensor, max_px: int, generator: Optional[torch.Generator] = None,
                 labels: tuple[Optional[torch.Tensor], ...] = ()) -> tuple[torch.Tensor, list[Optional[torch.Tensor]]]:
    """uint8 (B, H, W, 3) images shifted by integers in [-max_px, max_px] per item and axis; each
    label tensor (B, ..., 2) of normalised (u, v) is shifted alike (NaNs stay NaN)."""
    if max_px <= 0:
        return images, list(labels)
    B, H, W, _ = images.shape
    shifts = torch.randint(-max_px, max_px + 1, (B, 2), generator=generator)
    x = images.permute(0, 3, 1, 2).float()
    x = F.pad(x, (max_px, max_px, max_px, max_px), mode="replicate")
    out = torch.empty_like(images)
    for i in range(B):
        dx, dy = int(shifts[i, 0]), int(shifts[i, 1])
        y0, x0 = max_px - dy, max_px - dx
        out[i] = x[i, :, y0:y0 + H, x0:x0 + W].permute(1, 2, 0).round().to(images.dtype)
    scale = torch.tensor([1.0 / W, 1.0 / H])
    moved = []
    for lab in labels:
        if lab is None:
            moved.append(None)
            continue
        d = (shifts.float() * scale).to(lab.dtype).view(B, *([1] * (lab.dim() - 2)), 2)
        moved.append(lab + d)
    return out, moved
