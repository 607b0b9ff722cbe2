"""Target locator: where in the image is the object the instruction names?

A small conv net (GroupNorm, as Diffusion Policy's ResNet) whose later stages are modulated by the
instruction (FiLM), read out by a spatial softmax into K keypoints (u, v) in normalised image
coordinates. Convolution is translation-equivariant, so a "green hexagonal prism" recognised at
one place in the training layouts is recognised at any place of a held-out layout: the property
the ViT's pooled h_t lacked (docs/policy.md). Keypoint 0 is supervised with the named target's
position (the grounding loss); the others are free, as Diffusion Policy's spatial-softmax keypoints.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def _groups(ch: int) -> int:
    return 8 if ch % 8 == 0 else 1


class FiLMConvBlock(nn.Module):
    """conv3x3 -> GroupNorm -> FiLM(text) -> GELU, residual when the shape allows it."""

    def __init__(self, cin: int, cout: int, text_dim: int, stride: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride=stride, padding=1)
        self.norm = nn.GroupNorm(_groups(cout), cout)
        self.film = nn.Linear(text_dim, 2 * cout)
        nn.init.zeros_(self.film.weight)  # starts as an unconditioned block
        nn.init.zeros_(self.film.bias)
        self.residual = cin == cout and stride == 1

    def forward(self, x: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(text)[..., None, None].chunk(2, dim=1)
        y = F.gelu(self.norm(self.conv(x)) * (1 + scale) + shift)
        return x + y if self.residual else y


class TargetLocator(nn.Module):
    """(image in [-1, 1], pooled instruction vector) -> K keypoints (B, K, 2), (u, v) in [0, 1]."""

    def __init__(self, text_dim: int, image_size: int = 128, channels: int = 32, keypoints: int = 4) -> None:
        super().__init__()
        c, c2 = channels, 2 * channels
        self.image_size = image_size
        self.stem = nn.Sequential(nn.Conv2d(3, c, 5, stride=2, padding=2), nn.GroupNorm(_groups(c), c), nn.GELU())
        self.blocks = nn.ModuleList([FiLMConvBlock(c, c2, text_dim, stride=2), FiLMConvBlock(c2, c2, text_dim),
                                     FiLMConvBlock(c2, c2, text_dim)])
        self.to_maps = nn.Conv2d(c2, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        side = image_size // 4
        centres = (torch.arange(side, dtype=torch.float32) + 0.5) / side
        self.register_buffer("grid_u", centres.repeat(side), persistent=False)  # column of each cell
        self.register_buffer("grid_v", centres.repeat_interleave(side), persistent=False)  # row

    def forward(self, image: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        if image.shape[-1] != self.image_size or image.shape[-2] != self.image_size:
            image = F.interpolate(image, size=(self.image_size, self.image_size), mode="bilinear", antialias=True,
                                  align_corners=False)
        x = self.stem(image)
        for b in self.blocks:
            x = b(x, text)
        logits = self.to_maps(x).flatten(2).float() / self.log_temperature.float().exp()  # (B, K, h*w)
        p = logits.softmax(dim=-1)
        return torch.stack([p @ self.grid_u, p @ self.grid_v], dim=-1)


def keypoint_features(kp: torch.Tensor, bands: int) -> torch.Tensor:
    """(B, K, 2) in [0, 1] -> (B, K, 2 + 4 * bands): the raw position and sin/cos at octave frequencies."""
    x = kp * 2.0 - 1.0
    freqs = (2.0 ** torch.arange(bands, device=kp.device, dtype=kp.dtype)) * math.pi
    ang = x[..., None] * freqs  # (B, K, 2, bands)
    return torch.cat([x, ang.sin().flatten(-2), ang.cos().flatten(-2)], dim=-1)
