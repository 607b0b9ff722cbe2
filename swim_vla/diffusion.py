"""DDIM noise schedule and sampler (Diffusion Policy / OpenVLA-OFT settings), float32 maths.

Re-implemented (diffusers is not a dependency) to match diffusers' ``DDIMScheduler`` with
``beta_schedule="squaredcos_cap_v2"``, ``prediction_type="epsilon"``, ``clip_sample=True``,
``set_alpha_to_one=True``, ``timestep_spacing="leading"``, ``steps_offset=0``, ``eta=0``.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import torch


def cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """``squaredcos_cap_v2`` (Nichol & Dhariwal) betas, float32."""
    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta) for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float32)


class DDIMScheduler:
    """Forward noising q(x_n | x_0) and deterministic DDIM reverse steps."""

    def __init__(
        self,
        num_train_steps: int = 50,
        num_inference_steps: int = 10,
        clip_sample: bool = True,
        clip_sample_range: float = 1.0,
        set_alpha_to_one: bool = True,
    ) -> None:
        self.num_train_steps = num_train_steps
        self.betas = cosine_betas(num_train_steps)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        self.final_alpha_cumprod = torch.tensor(1.0) if set_alpha_to_one else self.alphas_cumprod[0]
        self.clip_sample = clip_sample
        self.clip_sample_range = clip_sample_range
        self.set_timesteps(num_inference_steps)

    def set_timesteps(self, num_inference_steps: int) -> None:
        """Leading spacing: with 50 train / 10 inference steps -> 45, 40, ..., 0."""
        if not 0 < num_inference_steps <= self.num_train_steps:
            raise ValueError(f"num_inference_steps must be in [1, {self.num_train_steps}], got {num_inference_steps}")
        self.num_inference_steps = num_inference_steps
        self.step_ratio = self.num_train_steps // num_inference_steps
        self.timesteps = (torch.arange(num_inference_steps) * self.step_ratio).flip(0).long()

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_n = sqrt(abar_n) x0 + sqrt(1 - abar_n) eps, computed in float32."""
        ab = self.alphas_cumprod.to(x0.device)[t].float()
        while ab.dim() < x0.dim():
            ab = ab.unsqueeze(-1)
        return (ab.sqrt() * x0.float() + (1 - ab).sqrt() * noise.float()).to(x0.dtype)

    def loss_weights(self, t: torch.Tensor, gamma: Optional[float]) -> torch.Tensor:
        """Per-sample eps-loss weight: min(SNR_t, gamma) / SNR_t (Hang et al. 2023), or 1 if gamma is None.

        For eps-prediction this equals 1 at high noise and SNR-proportionally less at low noise, where
        predicting eps needs x0 to ~1% and the loss is large, noisy and tells the model nothing about
        the condition."""
        if gamma is None:
            return torch.ones(t.shape, dtype=torch.float32, device=t.device)
        ab = self.alphas_cumprod.to(t.device)[t].float()
        snr = ab / (1 - ab)
        return snr.clamp(max=gamma) / snr

    def step(self, eps: torch.Tensor, t: int, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One deterministic DDIM step (eta=0); returns (x_prev, predicted clipped x0)."""
        eps = eps.float()
        x = x.float()
        prev_t = t - self.step_ratio
        ab_t = self.alphas_cumprod[t]
        ab_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else self.final_alpha_cumprod
        x0 = (x - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()
        if self.clip_sample:
            x0 = x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        x_prev = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
        return x_prev, x0

    @torch.no_grad()
    def sample(
        self,
        eps_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        shape: tuple[int, ...],
        generator: Optional[torch.Generator] = None,
        device: torch.device | str = "cpu",
    ) -> torch.Tensor:
        """Run the full reverse chain from N(0, I); ``eps_fn(x_n, n_batch)`` predicts the noise.

        One noise draw of shape ``shape[1:]`` starts every batch item: DDIM is deterministic after
        it, so an item's sample depends on the seed alone, never on what it is batched with.
        """
        x = torch.randn(shape[1:], generator=generator, dtype=torch.float32, device="cpu")
        x = x.expand(shape).contiguous().to(device)
        for t in self.timesteps.tolist():
            n = torch.full((shape[0],), t, dtype=torch.long, device=device)
            x, _ = self.step(eps_fn(x, n), t, x)
        return x
