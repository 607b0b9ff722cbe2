"""Bounds normalisation (OpenVLA-OFT's BOUNDS_Q99 and BOUNDS) for commands and tendon lengths.

``clip(2 (x - lo) / (hi - lo + 1e-8) - 1, -1, 1)``; dimensions that are constant in the data
(min == max) map to 0; inverse ``0.5 (a + 1) (hi - lo + 1e-8) + lo``. ``bounds_q99``: lo, hi = the
1st/99th percentiles (values beyond them are clipped); ``bounds``: the minimum and maximum. The bounds
come from the dataset's ``.stats`` and are stored in the checkpoint, never hard-coded. (The
``q01``/``q99`` attribute and key names are the low/high bounds whichever kind chose them.)
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

EPS = 1e-8
#: Normalisation kind -> the ``stats`` keys of its low and high bounds.
KINDS = {"bounds_q99": ("q01", "q99"), "bounds": ("min", "max")}


class Normalizer:
    """Per-dimension low/high bounds (``q01``/``q99``) for one quantity (e.g. ``commands``), chosen by
    ``kind`` (a key of ``KINDS``)."""

    def __init__(self, name: str, q01: Any, q99: Any, vmin: Any = None, vmax: Any = None,
                 kind: str = "bounds_q99") -> None:
        self.name = name
        self.kind = kind
        self.q01 = np.asarray(q01, dtype=np.float32).reshape(-1)
        self.q99 = np.asarray(q99, dtype=np.float32).reshape(-1)
        if self.q01.shape != self.q99.shape:
            raise ValueError(f"stats[{name!r}]: q01 {self.q01.shape} and q99 {self.q99.shape} differ in shape")
        if not (np.isfinite(self.q01).all() and np.isfinite(self.q99).all()):
            raise ValueError(f"stats[{name!r}]: q01/q99 must be finite")
        if (self.q99 < self.q01).any():
            raise ValueError(f"stats[{name!r}]: q99 < q01 in some dimension")
        lo = self.q01 if vmin is None else np.asarray(vmin, dtype=np.float32).reshape(-1)
        hi = self.q99 if vmax is None else np.asarray(vmax, dtype=np.float32).reshape(-1)
        self.constant = (hi - lo) == 0

    @property
    def dim(self) -> int:
        return int(self.q01.shape[0])

    @classmethod
    def from_stats(cls, name: str, stats: Mapping[str, Any], kind: str = "bounds_q99") -> "Normalizer":
        if kind not in KINDS:
            raise ValueError(f"normalisation of {name!r}: unknown kind {kind!r} (expected one of {list(KINDS)})")
        if name not in stats:
            raise KeyError(f"dataset stats lack {name!r} (have {sorted(stats)})")
        s = stats[name]
        lo, hi = KINDS[kind]
        for k in (lo, hi):
            if k not in s:
                raise KeyError(f"dataset stats[{name!r}] lacks {k!r} (normalisation {kind})")
        return cls(name, s[lo], s[hi], s.get("min"), s.get("max"), kind=kind)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "q01": self.q01.tolist(), "q99": self.q99.tolist(),
                "constant": self.constant.tolist()}

    @classmethod
    def from_dict(cls, name: str, d: Mapping[str, Any]) -> "Normalizer":
        kind = d.get("kind", "bounds_q99")  # checkpoints before the kind was stored are all bounds_q99
        if kind not in KINDS:
            raise ValueError(f"stats[{name!r}].kind: unknown normalisation {kind!r} (expected one of {list(KINDS)})")
        n = cls(name, d["q01"], d["q99"], kind=kind)
        n.constant = np.asarray(d.get("constant", [False] * n.dim), dtype=bool)
        return n

    def _t(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        kw = dict(device=x.device, dtype=torch.float32)
        return torch.as_tensor(self.q01, **kw), torch.as_tensor(self.q99, **kw), torch.as_tensor(self.constant, device=x.device)

    def normalize(self, x: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float32)
        lo, hi, const = self._t(x)
        y = torch.clamp(2 * (x - lo) / (hi - lo + EPS) - 1, -1, 1)
        return torch.where(const, torch.zeros_like(y), y)

    def unnormalize(self, a: torch.Tensor | np.ndarray) -> torch.Tensor:
        a = torch.as_tensor(a, dtype=torch.float32)
        lo, hi, _ = self._t(a)
        return 0.5 * (a + 1) * (hi - lo + EPS) + lo


def normalizers_from_stats(stats: Mapping[str, Any], kinds: Mapping[str, str] | None = None) -> dict[str, Normalizer]:
    """Command and tendon normalisers from a dataset's ``.stats``; ``kinds`` maps a quantity to its
    normalisation (``KINDS``; default ``bounds_q99``), e.g. ``config.normalization``'s."""
    kinds = kinds or {}
    return {k: Normalizer.from_stats(k, stats, kinds.get(k, "bounds_q99")) for k in ("commands", "tendons")}


#: Quantile of |change| that bounds the tendon-change normaliser (both columns share it, so the
#: bounds are mirror-symmetric and a mirrored dataset needs no other).
DELTA_QUANTILE = 0.99


def delta_normalizer(tendon_series: Any) -> Normalizer:
    """Normaliser of the per-step change of the tendon lengths (``tendon_velocity`` checkpoints),
    from every episode's tendon-length series: symmetric bounds +-q99 |change|."""
    deltas = [np.abs(np.diff(np.asarray(t, np.float64), axis=0)).reshape(-1) for t in tendon_series if len(t) > 1]
    if not deltas:
        raise ValueError("no episode with two steps or more: the tendon change cannot be normalised")
    b = float(np.quantile(np.concatenate(deltas), DELTA_QUANTILE))
    dim = int(np.asarray(tendon_series[0]).shape[-1])
    return Normalizer("tendon_deltas", [-b] * dim, [b] * dim)


#: The episode clock reads -1 at an episode's first command and +1 from this many commands on
#: (the evaluation's 100-step limit; the demonstrations are shorter).
CLOCK_SPAN_STEPS = 100


def clock_feature(steps: Any) -> torch.Tensor:
    """The episode clock as the proprio token reads it, (B, 1) in [-1, 1], from the number of
    commands executed since the episode began (B,)."""
    s = torch.as_tensor(steps, dtype=torch.float32).reshape(-1, 1)
    if not torch.isfinite(s).all() or (s < 0).any():
        raise ValueError(f"episode clock: step counts must be finite and >= 0, got {s.flatten().tolist()}")
    return 2.0 * (s / CLOCK_SPAN_STEPS).clamp(max=1.0) - 1.0


def proprio_input(norms: Mapping[str, Normalizer], tendons: Any, previous: Any = None,
                  velocity: bool = False, steps: Any = None, last_command: Any = None) -> torch.Tensor:
    """What the proprio token reads: normalised lengths; with ``velocity`` their normalised change
    since ``previous`` (the lengths one step earlier; None: at rest); with ``steps`` (commands
    executed so far, one per row) the episode clock; with ``last_command`` (the command sent before
    the frame, zeros before the first) that command, normalised as commands are. Training and the
    Policy both build it here."""
    t = torch.as_tensor(tendons, dtype=torch.float32)
    parts = [norms["tendons"].normalize(t)]
    if velocity:
        p = t if previous is None else torch.as_tensor(previous, dtype=torch.float32)
        parts.append(norms["tendon_deltas"].normalize(t - p))
    if steps is not None:
        parts.append(clock_feature(steps).reshape(*t.shape[:-1], 1))
    if last_command is not None:
        parts.append(norms["commands"].normalize(torch.as_tensor(last_command, dtype=torch.float32)))
    return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]
