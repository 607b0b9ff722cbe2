"""Action heads (diffusion eps_psi, L1 MLP-ResNet) and the VSP head, all reading h_t.

h_t is the (B, H, D) final hidden state of the trunk's H action-query tokens, computed once per
query. The diffusion head turns it into a conditioning vector once (``condition``) and then runs
only its own small MLP-ResNet per denoising step, so 10 DDIM steps cost ~10 small MLPs, not 10
trunk passes.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class MLPResNetBlock(nn.Module):
    """OpenVLA-OFT block: x + ReLU(Linear(LayerNorm(x)))."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.ffn = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.ffn(x)


class MLPResNet(nn.Module):
    """OpenVLA-OFT MLP-ResNet: LayerNorm, Linear, ReLU, residual blocks, LayerNorm, Linear."""

    def __init__(self, num_blocks: int, input_dim: int, hidden_dim: int, output_dim: int) -> None:
        super().__init__()
        self.layer_norm1 = nn.LayerNorm(input_dim)
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.relu = nn.ReLU()
        self.blocks = nn.ModuleList([MLPResNetBlock(hidden_dim) for _ in range(num_blocks)])
        self.layer_norm2 = nn.LayerNorm(hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, output_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.fc1(self.layer_norm1(x)))
        for b in self.blocks:
            x = b(x)
        return self.fc2(self.layer_norm2(x))


class L1RegressionHead(nn.Module):
    """Deterministic H-step regressor: each action-query token -> its step's N_a commands."""

    def __init__(self, trunk_dim: int, hidden_dim: int, action_dim: int, num_blocks: int = 2) -> None:
        super().__init__()
        self.model = MLPResNet(num_blocks, trunk_dim, hidden_dim, action_dim)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.model(h)  # (B, H, action_dim), normalised units


def sinusoidal_embedding(n: torch.Tensor, dim: int) -> torch.Tensor:
    """Standard sinusoidal embedding of integer diffusion steps, (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=n.device, dtype=torch.float32) / half)
    ang = n.float()[:, None] * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class FiLMResBlock(nn.Module):
    """Pre-LN residual MLP block whose normalised input is scaled/shifted by the condition."""

    def __init__(self, dim: int, cond_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False)
        self.film = nn.Linear(cond_dim, 2 * dim)
        self.ffn = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(c).chunk(2, dim=-1)
        return x + self.ffn(self.norm(x) * (1 + scale) + shift)


class DiffusionHead(nn.Module):
    """eps_psi(a_n, n, h_t): predicts the noise added to a normalised (H, N_a) command chunk.

    The whole chunk is one vector so the head models the joint distribution across steps and
    channels; h_t enters through FiLM after one projection that ``condition`` computes once.
    """

    def __init__(self, trunk_dim: int, horizon: int, action_dim: int, hidden_dim: int, num_blocks: int, time_dim: int,
                 null_condition: bool = False) -> None:
        super().__init__()
        self.horizon, self.action_dim, self.time_dim = horizon, action_dim, time_dim
        # the learned "no condition" of classifier-free guidance (only when it is trained)
        self.null_cond = nn.Parameter(torch.zeros(hidden_dim)) if null_condition else None
        self.cond_norm = nn.LayerNorm(trunk_dim)
        self.cond_proj = nn.Sequential(nn.Linear(horizon * trunk_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, hidden_dim))
        self.time_mlp = nn.Sequential(nn.Linear(time_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, hidden_dim))
        self.in_proj = nn.Linear(horizon * action_dim, hidden_dim)
        self.blocks = nn.ModuleList([FiLMResBlock(hidden_dim, hidden_dim) for _ in range(num_blocks)])
        self.out_norm = nn.LayerNorm(hidden_dim)
        self.out = nn.Linear(hidden_dim, horizon * action_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def condition(self, h: torch.Tensor) -> torch.Tensor:
        """Once per query: (B, H, D) -> (B, hidden)."""
        return self.cond_proj(self.cond_norm(h).flatten(1))

    def forward(self, a_noisy: torch.Tensor, n: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = nn.functional.gelu(cond + self.time_mlp(sinusoidal_embedding(n, self.time_dim)))
        x = self.in_proj(a_noisy.flatten(1)) + c  # condition enters the input as well as every FiLM
        for b in self.blocks:
            x = b(x, c)
        return self.out(self.out_norm(x)).view(-1, self.horizon, self.action_dim)


class VSPHead(nn.Module):
    """v_phi: two-layer MLP (hidden 512, GELU, linear) on pooled h_t -> N_b ordered anchors (u, v).

    With ``num_anchors=1`` it is also the grounding head (the named target's (u, v))."""

    def __init__(self, trunk_dim: int, hidden_dim: int = 512, num_anchors: int = 4) -> None:
        super().__init__()
        self.num_anchors = num_anchors
        self.mlp = nn.Sequential(nn.Linear(trunk_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, num_anchors * 2))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.mlp(h.mean(dim=1)).view(-1, self.num_anchors, 2)
