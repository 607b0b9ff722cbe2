"""Temporal ensembling of overlapping action chunks (ACT, Zhao et al. 2023).

A policy queried every K < H steps predicts each future step several times, once per chunk that
covers it. Instead of executing only the newest chunk (and jumping when it disagrees with the one
before), the command for a step is the weighted mean of every prediction of it, with weights
exp(-m * i) where i = 0 is the *oldest* prediction, as ACT weighs them: m = 0 is the plain mean,
a larger m trusts the earlier plans more. Why here: the grasp profile restarts at chunk
boundaries (docs/policy.md, "An inference lever"); blending keeps the phase of the plan already
under way while still reading the newest observation.
"""

from __future__ import annotations

import numpy as np


class TemporalEnsemble:
    """The chunks predicted so far and the command each step gets from them."""

    def __init__(self, decay: float) -> None:
        if not np.isfinite(decay) or decay < 0:
            raise ValueError(f"ensemble decay must be a finite number >= 0, got {decay}")
        self.decay = float(decay)
        self._chunks: list[tuple[int, np.ndarray]] = []  # (first step it predicts, (H, D) chunk), oldest first

    def add(self, start_step: int, chunk: np.ndarray) -> None:
        """Record a chunk whose row 0 is the command for ``start_step``."""
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 2 or len(chunk) == 0:
            raise ValueError(f"a chunk must be a non-empty (H, D) array, got shape {chunk.shape}")
        if self._chunks and start_step < self._chunks[-1][0]:
            raise ValueError(f"chunks must be added in time order: step {start_step} after {self._chunks[-1][0]}")
        self._chunks.append((int(start_step), chunk))

    def command(self, step: int) -> np.ndarray:
        """The weighted mean of every recorded prediction of ``step`` (chunks that no longer reach
        ``step`` or later are dropped: steps are asked for in time order)."""
        self._chunks = [(s, c) for s, c in self._chunks if s + len(c) > step]
        rows = [c[step - s] for s, c in self._chunks if s <= step]
        if not rows:
            raise ValueError(f"no recorded chunk predicts step {step}")
        weights = np.exp(-self.decay * np.arange(len(rows)))
        return (weights[:, None] * np.stack(rows)).sum(axis=0) / weights.sum()
