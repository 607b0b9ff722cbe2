"""Quasi-static map: net drive torque -> equilibrium body shape of the free (object-less) robot.

With pull-only tendons on both edges the bending moment at every joint is (F_left - F_right) * d_i,
so the held equilibrium shape of the straight-reset body is (up to tendon friction) a function of
one signed number, the net torque. Sweeping it once gives a table that turns "where is the target"
into "which torque puts the distal body there" without rolling anything out, which is what makes
reaching and grasping search cheap. The map is deterministic and cached on disk per model
parameter set (``cache_dir()``), so workers build it at most once.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Net torque levels per side (0 .. torque_max), settle steps per level.
LEVELS = 61
SETTLE_STEPS = 4
MAP_VERSION = 1


def cache_dir() -> Path:
    """``$SWIM_DEMOS_CACHE`` or ``~/.cache/swim_demos`` (created on demand)."""
    root = Path(os.environ.get("SWIM_DEMOS_CACHE", Path.home() / ".cache" / "swim_demos"))
    root.mkdir(parents=True, exist_ok=True)
    return root


@dataclass(frozen=True)
class QuasiStaticMap:
    """Equilibrium backbones for signed net torques (+ = left drive, - = right drive).

    torques:     (K,) sorted signed net torque, N m
    backbones:   (K, L+1, 2) table-frame backbone at equilibrium, m
    half_widths: (L,) link half-widths (for surface gaps)
    """

    torques: np.ndarray
    backbones: np.ndarray
    half_widths: np.ndarray

    def state(self, k: int) -> Any:
        from spirob.state import BodyState

        return BodyState(backbone=self.backbones[k], link_half_widths=self.half_widths)

    def side(self, sign: float) -> np.ndarray:
        """Indices of the levels that bend to one side (sign > 0: left), in increasing |torque|."""
        idx = np.nonzero(self.torques * sign >= 0)[0]
        return idx[np.argsort(np.abs(self.torques[idx]))]


def _params_key(params: Any) -> str:
    blob = json.dumps({"v": MAP_VERSION, "levels": LEVELS, "settle": SETTLE_STEPS, "params": asdict(params)},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def compute(env: Any) -> QuasiStaticMap:
    """Sweep each drive from 0 to torque_max on the straight, object-less body (~2 s)."""
    from spirob.scene import Direction, SceneSpec, Task

    spec = SceneSpec(task=Task.PACKING, instruction="quasi-static sweep", direction=Direction.LEFT)
    tmax = float(env.command_high.min())
    levels = np.linspace(0.0, tmax, LEVELS)
    torques, backbones = [], []
    for ch, sign in ((0, 1.0), (1, -1.0)):
        env.reset(spec)
        for k, tau in enumerate(levels):
            u = np.zeros(2)
            u[ch] = tau
            for _ in range(SETTLE_STEPS):
                env.step(u)
            if ch == 1 and k == 0:
                continue  # zero torque is already in the left sweep
            torques.append(sign * tau)
            backbones.append(env.backbone().copy())
    order = np.argsort(torques)
    hw = env.params.link_widths() / 2
    return QuasiStaticMap(np.asarray(torques)[order], np.asarray(backbones)[order], np.asarray(hw, float))


_MEMO: dict[str, QuasiStaticMap] = {}


def load(env: Any) -> QuasiStaticMap:
    """The map for ``env``'s model parameters: memory, then the disk cache, else computed + saved."""
    key = _params_key(env.params)
    if key in _MEMO:
        return _MEMO[key]
    path = cache_dir() / f"qsmap-{key}.npz"
    qs = None
    if path.exists():
        try:
            with np.load(path) as z:
                qs = QuasiStaticMap(z["torques"], z["backbones"], z["half_widths"])
        except (OSError, ValueError, KeyError):
            qs = None  # corrupt cache file: rebuild it
    if qs is None:
        qs = compute(env)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, torques=qs.torques, backbones=qs.backbones, half_widths=qs.half_widths)
        os.replace(tmp, path)
    _MEMO[key] = qs
    return qs


def target_gaps(qs: QuasiStaticMap, target: Any, distal_fraction: float | None = None) -> np.ndarray:
    """(K,) smallest body-surface gap to the target outline at each level (distal part only if given)."""
    from spirob.success import surface_gaps

    out = np.empty(len(qs.torques))
    for k in range(len(qs.torques)):
        _, arc, gap, _ = surface_gaps(qs.state(k), target)
        if distal_fraction is not None:
            gap = gap[arc >= (1.0 - distal_fraction) * arc[-1]]
        out[k] = gap.min()
    return out


def target_side_gaps(
    target: Any, distal_fraction: float | None = None
) -> tuple[QuasiStaticMap, float, np.ndarray, np.ndarray]:
    """What the reaching and grasping experts start from: the default model's map, the target's
    side (+1 left, -1 right), the levels bending towards it (increasing |torque|), and each such
    level's gap to the target."""
    from swim_demos import sim

    qs = load(sim.physics_env())
    side = 1.0 if target.y >= 0 else -1.0
    idx = qs.side(side)
    return qs, side, idx, target_gaps(qs, target, distal_fraction)[idx]
