"""Reaching expert: pick a held net torque from the quasi-static map, then vary how to get there.

The quasi-static map says which held net torques put the free body's distal quarter within the
reach threshold of the target (the *band*). A candidate ramps the target-side drive to a torque
from the band (with speed, shape, onset delay, a brief overshoot and co-contraction sampled) and
holds it; the rollout verifies the final state. Parameters x in [0, 1]^7:

    x0 position in the band             x1 ramp steps 1..25         x2 ramp exponent 0.5..2
    x3 co-contraction (30 % none)       x4 onset delay 0..5 steps   x5 hold 3..10 steps
    x6 overshoot (60 % none, else up to +60 % for 2 steps before settling)

When the free body never gets close (the map's best gap is above the threshold) the band is the
few levels around the closest one and the CEM in ``search`` takes over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spirob.scene import SceneSpec, Task
from spirob.success import REACH_DISTAL_FRACTION, REACH_MAX_GAP
from swim_demos.experts.base import SearchStats
from swim_demos.experts.search import SearchConfig, gated, ramp, run_search, two_channel

#: Band margin: levels whose free-body distal gap is below this fraction of the threshold.
BAND_MARGIN = 0.6


@dataclass
class ReachProfiles:
    """The reach profile family for one condition: ``band`` = sorted |net torque| candidates."""

    side: float
    band: np.ndarray
    tmax: float
    dim: int = 7

    def build(self, x: np.ndarray) -> np.ndarray:
        lo, hi = float(self.band[0]), float(self.band[-1])
        tau = lo + x[0] * (hi - lo)
        steps = 1 + int(round(24 * x[1]))
        gamma = 0.5 + 1.5 * x[2]
        co = 0.05 * gated(x[3], 0.3)
        delay = int(round(5 * x[4]))
        hold = 3 + int(round(7 * x[5]))
        over = 0.6 * gated(x[6], 0.6)
        act = [np.zeros(delay), ramp(tau * (1 + over), steps, gamma)]
        if over > 0:
            act.append(np.full(1, tau * (1 + over)))
        act.append(np.full(hold, tau))
        a = np.concatenate(act)
        p = co * np.minimum(1.0, np.arange(1, len(a) + 1) / max(1, delay + steps))
        return np.clip(two_channel(a + p, p, self.side), 0.0, self.tmax)


def reach_score(res) -> float:
    return -res.metrics["distal_gap_m"]


class ReachingExpert:
    """``Expert`` for reaching (see module docstring)."""

    task = Task.REACHING

    def __init__(self, config: SearchConfig = SearchConfig(max_rollouts=64, early_stop=False)):
        self.config = config.validate()
        self.last_search: SearchStats | None = None

    def profiles(self, spec: SceneSpec) -> ReachProfiles:
        from swim_demos import sim
        from swim_demos.experts import quasistatic as qsm

        target = spec.target
        qs, side, idx, gaps = qsm.target_side_gaps(target, REACH_DISTAL_FRACTION)
        mags = np.abs(qs.torques[idx])
        good = np.nonzero(gaps <= BAND_MARGIN * REACH_MAX_GAP)[0]
        if good.size == 0:
            k = int(np.argmin(gaps))
            good = np.arange(max(0, k - 2), min(len(idx), k + 3))
        else:  # the first contiguous run: beyond it the body has curled past the target
            run = np.split(good, np.nonzero(np.diff(good) > 1)[0] + 1)[0]
            good = run
        return ReachProfiles(side, np.sort(mags[good]), sim.torque_range()[1])

    def plan(self, spec: SceneSpec, rng: np.random.Generator, n: int = 4,
             prefix: np.ndarray | None = None) -> list[np.ndarray]:
        if spec.task is not Task.REACHING or spec.target is None:
            raise ValueError(f"{spec.condition_id}: ReachingExpert needs a reaching spec with a target")
        self.last_search = stats = SearchStats()
        family = self.profiles(spec)
        stats.extra["band_nm"] = [float(family.band[0]), float(family.band[-1])]
        return run_search(spec, family, rng, n, reach_score, self.config, stats, label="reaching expert",
                          prefix=prefix)
