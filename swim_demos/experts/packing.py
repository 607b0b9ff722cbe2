"""A sampling expert for packing: smooth parametric torque ramps on the instructed side.

Packing only needs the tendon on the instructed side pulled hard enough, long enough, for the
body to roll into a spiral from the tip; how fast and with what profile is free, which is exactly
the multiplicity the diffusion head should see. Each candidate is

    active(t)  = P * s(t / t_r)^gamma for t < t_r, then P (hold);   s = identity or smoothstep
    passive(t) = c * P * min(1, t / t_r)                              (a little co-contraction)

with peak P, ramp time t_r, shape gamma, smoothstep on/off, co-contraction c and hold time sampled
from ``rng``. Candidates are rolled out without rendering; successes (``spirob.success``) are
pooled and a farthest-point subset of ``n`` mutually distinct ones is returned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from spirob.scene import Direction, SceneSpec, Task
from swim_demos.experts.base import ExpertPlanError, SearchStats, min_distance, select_distinct


@dataclass(frozen=True)
class PackingRanges:
    """Sampling ranges (fractions of the torque range / steps of 0.1 s)."""

    peak: tuple[float, float] = (0.3, 1.0)
    ramp_steps: tuple[int, int] = (3, 30)
    gamma: tuple[float, float] = (0.5, 2.0)
    hold_steps: tuple[int, int] = (8, 20)
    co_contraction: tuple[float, float] = (0.0, 0.15)
    batch: int = 6  # candidates sampled per round
    max_rollouts: int = 60


class PackingExpert:
    """``Expert`` for the packing task (see module docstring)."""

    task = Task.PACKING

    def __init__(self, ranges: PackingRanges = PackingRanges()):
        self.ranges = ranges
        self.last_search: SearchStats | None = None

    def sample(self, rng: np.random.Generator, direction: Direction, tmin: float, tmax: float) -> np.ndarray:
        r = self.ranges
        span = tmax - tmin
        peak = rng.uniform(*r.peak) * span
        tr = int(rng.integers(r.ramp_steps[0], r.ramp_steps[1] + 1))
        gamma = rng.uniform(*r.gamma)
        smooth = bool(rng.integers(0, 2))
        hold = int(rng.integers(r.hold_steps[0], r.hold_steps[1] + 1))
        co = rng.uniform(*r.co_contraction)
        t = np.arange(tr + hold, dtype=np.float64)
        x = np.clip((t + 1) / tr, 0.0, 1.0)
        if smooth:
            x = x * x * (3 - 2 * x)
        active = peak * x**gamma
        passive = co * peak * np.clip((t + 1) / tr, 0.0, 1.0)
        left, right = (active, passive) if direction is Direction.LEFT else (passive, active)
        return np.clip(np.stack([left, right], axis=1) + tmin, tmin, tmax)

    def plan(self, spec: SceneSpec, rng: np.random.Generator, n: int = 4,
             prefix: np.ndarray | None = None) -> list[np.ndarray]:
        from swim_demos import sim
        from swim_demos.experts.search import continue_after

        if spec.task is not Task.PACKING or spec.direction is None:
            raise ValueError(f"{spec.condition_id}: PackingExpert needs a packing spec with a direction")
        t0 = time.perf_counter()
        tmin, tmax = sim.torque_range()
        thr = min_distance(tmax, tmin)
        stats = SearchStats()
        pool: list[np.ndarray] = []
        chosen = None
        while stats.rollouts < self.ranges.max_rollouts:
            for _ in range(self.ranges.batch):
                cand = self.sample(rng, spec.direction, tmin, tmax)
                if prefix is not None:  # plan on from where the prefix leaves the body
                    cand = continue_after(prefix, cand).astype(cand.dtype)
                stats.rollouts += 1
                if sim.rollout(spec, cand).success:
                    stats.accepted += 1
                    pool.append(cand)
            chosen = select_distinct(pool, n, thr)
            if chosen is not None:
                break
        stats.seconds = time.perf_counter() - t0
        self.last_search = stats
        if chosen is None:
            raise ExpertPlanError(f"{spec.condition_id}: found {len(pool)} successful packing sequences in "
                                  f"{stats.rollouts} rollouts but not {n} mutually distinct ones")
        return [pool[i].astype(np.float32) for i in chosen]
