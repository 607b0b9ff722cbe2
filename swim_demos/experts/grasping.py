"""Grasping expert: an optional swing / pre-curl phase, then a wrap ramp on the target's side.

The body curls from the tip, so whether the distal loop closes *around* an anchored target (and
not onto its near face) depends on where the loop is when the tip first meets it: the swing away
from the target, a small pre-curl, the ramp speed and its peak move that moment. The quasi-static
map gives the net torque at which the free body first touches the target; ramp peaks are sampled
from there up to the drive limit.

Release and re-wrap: on non-convex or cornered targets (pentagram points, prism corners) the thin
tip catches on the outline and the wrap stalls at ~270-280 deg however hard the drive pulls
(measured on stars: the best of 150 single-ramp rollouts stopped at 278 deg). Dropping the
active drive for a few steps lets the caught tip spring free while the loop stays round the
target; pulling again then winds it on past the catch (on the same star 300 deg, in 10 of 12
release level / duration / rate variants). So most profiles append a release to a sampled
fraction of the peak and a second ramp to the drive limit. Parameters x in [0, 1]^12:

    x0 swing amplitude (passive drive, 40 % of samples none)  x1 swing/pre-curl steps 2..8
    x2 pre-curl on the active drive (50 % none)               x3 ramp speed (log 1..30 mN m/step)
    x4 ramp peak (contact torque .. torque_max)               x5 co-contraction (30 % none)
    x6 onset delay 0..4 steps                                 x7 ramp shape exponent 0.6..1.8
    x8 release (25 % none)                                    x9 release level 0..70 % of peak
    x10 release steps 1..5                                    x11 re-wrap speed (log 4..20 mN m/step)

Rollouts stop early at a wrap that survives a 3-step hold (``search.rollout``).

The canonical variant (``CanonicalGraspingExpert``, ``--expert grasping=canonical``): the same
family without the swing and the pre-curl (every grasp starts with the same slight lean away that
the building co-contraction gives, not with a swing of its own size and length), sampled near one
canonical profile first, and the four demonstrations chosen as alike as the distinctness threshold
allows (``select_compact``). Why: in the default dataset the four demonstrations of a condition
start from one identical frame, yet 85 of 148 conditions mix grasps that swing away first with
grasps that do not, and 97 mix grasps with and without a release; a policy sees only the frame, so
it has to guess which of them it is in, chunk after chunk.

The ratchet variant (``RatchetGraspingExpert``, ``--expert grasping=ratchet``): a ramp, then one to
four cycles of *ease and re-pull* (the active drive eased to 30-95 % of its level while the passive
one rises by up to 0.10 N m, then pulled on past the last level, each cycle a step nearer the drive
limit). Why: a profile grasps a box only if its one release comes while the tip is free of the
corner it caught on, so a box grasp holds for that timing alone (perturbed by a policy-sized
command error, canonical box grasps grasp in 0.32 of replays, cylinders in 0.54); every cycle of a
ratchet is another chance for the caught tip to spring past the corner and wind on, and the
refined grasps that did grasp boxes (docs/tasks.md) ease and re-pull short of the limit in just
this way. Sampled round one canonical ratchet (``RATCHET_X``), the four chosen compactly, as the
canonical variant.

Branching at the stall (``GraspProfiles.tails``, ``SearchConfig.branch_min_score``): a rollout
that came within ~30 deg of a grasp (score >= 355: >= 3 links and a ~265 deg wrap) is continued
from its best step, not from where the profile planned its release: hold there while pulling
harder and/or changing the co-contraction (a wrap that passed 290 only transiently is kept
there), or release and re-wrap from that moment. Measured on the 8 train stars the plain search
failed (40-rollout search, 3 near misses each): 4 got verified continuations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from spirob.scene import SceneSpec, Task
from swim_demos.experts.base import MAX_STEPS, SearchStats
from swim_demos.experts.search import SearchConfig, gated, log_range, ramp, run_search, two_channel

MAX_RAMP_STEPS = 40
TAIL_STEPS = 4
#: Fraction of profiles without the release / re-wrap phase (gate on x8).
RELEASE_GATE = 0.25
#: Branch tails (see module doc): (active +, passive +) N m holds, and (release level as a
#: fraction of the active drive, re-wrap rate N m/step) releases.
TAIL_HOLDS = ((0.0, 0.0), (0.01, -0.03), (0.01, 0.0), (0.01, 0.02), (0.01, 0.04),
              (0.15, -0.03), (0.15, 0.0), (0.15, 0.02), (0.15, 0.04))
TAIL_HOLD_STEPS = 6
TAIL_RELEASES = ((0.0, 0.006), (0.0, 0.015), (0.3, 0.006), (0.3, 0.015))
#: Score (grasp_score) from which a failed rollout is branched: >= 3 links and ~265 deg.
BRANCH_MIN_SCORE = 355.0
#: The grasping experts' search: 120 rollouts, co-contraction variants clipped at the drive limit,
#: near misses branched.
GRASP_SEARCH = SearchConfig(max_rollouts=120, lift_clip=True, branch_min_score=BRANCH_MIN_SCORE)


@dataclass
class GraspProfiles:
    """The grasp profile family for one condition (side and torque scale from the map)."""

    side: float
    tau_contact: float
    tmax: float
    dim: int = 12

    def build(self, x: np.ndarray) -> np.ndarray:
        swing_amp = 0.08 * gated(x[0], 0.4)
        pre_steps = 2 + int(round(6 * x[1]))
        precurl = 0.02 * gated(x[2], 0.5)
        rate = log_range(x[3], 0.001, 0.03)
        lo = min(self.tau_contact, 0.8 * self.tmax)
        peak = lo + x[4] * (self.tmax - lo)
        co = 0.05 * gated(x[5], 0.3)
        delay = int(round(4 * x[6]))
        gamma = 0.6 + 1.2 * x[7]
        act, pas = [np.zeros(delay)], [np.zeros(delay)]
        if swing_amp > 0 or precurl > 0:
            act.append(np.full(pre_steps, precurl))
            pas.append(np.full(pre_steps, swing_amp))
        start = precurl
        steps = int(np.clip(math.ceil((peak - start) / rate), 1, MAX_RAMP_STEPS))
        act.append(ramp(peak, steps, gamma, start))
        pas.append(co * np.minimum(1.0, np.arange(1, steps + 1) / 5.0))  # release swing, build co
        act.append(np.full(TAIL_STEPS, peak))
        pas.append(np.full(TAIL_STEPS, co))
        if x[8] >= RELEASE_GATE:  # release the caught tip, then wind on to the drive limit
            low = 0.7 * x[9] * peak
            act.append(np.full(1 + int(round(4 * x[10])), low))
            rerate = log_range(x[11], 0.004, 0.02)
            up = int(np.clip(math.ceil((self.tmax - low) / rerate), 1, MAX_RAMP_STEPS))
            act.append(ramp(self.tmax, up, 1.0, low))
            act.append(np.full(TAIL_STEPS, self.tmax))
            pas.append(np.full(len(act[-3]) + up + TAIL_STEPS, co))
        seq = two_channel(np.concatenate(act), np.concatenate(pas), self.side)
        return np.clip(seq, 0.0, self.tmax)

    def tails(self, command: np.ndarray) -> list[np.ndarray]:
        """Continuations from a near miss whose command was ``command`` (left, right): holds
        with the active drive a little / fully harder and the passive drive -30..+40 mN m, and
        releases (active to 0 or 30 %) followed by a slow or fast re-wrap to the drive limit."""
        a = 0 if self.side > 0 else 1
        c = np.clip(np.asarray(command, np.float64), 0.0, self.tmax)
        out: list[np.ndarray] = []
        for da, dp in TAIL_HOLDS:
            u = c.copy()
            u[a] = min(self.tmax, c[a] + da)
            u[1 - a] = float(np.clip(c[1 - a] + dp, 0.0, self.tmax))
            out.append(np.repeat(u[None], TAIL_HOLD_STEPS, axis=0))
        for frac, rate in TAIL_RELEASES:
            low = frac * c[a]
            up = ramp(self.tmax, int(math.ceil((self.tmax - low) / rate)), 1.0, low)
            act = np.concatenate([np.full(2, low), up, np.full(3, self.tmax)])
            seq = np.repeat(c[None], len(act), axis=0)
            seq[:, a] = act
            out.append(seq)
        return out


#: The canonical profile: the median of the parameters that grasped 32 training conditions when
#: sampled uniformly without swing and pre-curl (185 successes): no swing, no pre-curl, a 2-step
#: onset delay, co-contraction ~45 mN m, a slowish ramp (~2.4 mN m/step, shape 1.3) to 64 % of the
#: way from contact to the drive limit, then a release to half the peak for 4 steps and a re-wrap
#: (used only if the ramp stalls: rollouts end at a held wrap).
CANONICAL_X = np.array([0.0, 0.5, 0.0, 0.26, 0.64, 0.9, 0.5, 0.56, 0.54, 0.71, 0.63, 0.62])
#: Spread of the canonical variant's fresh samples round ``CANONICAL_X`` (x units).
CANONICAL_STD = 0.15


@dataclass
class CanonicalGraspProfiles(GraspProfiles):
    """``GraspProfiles`` without the swing and the pre-curl, sampled round ``CANONICAL_X``.

    The co-contraction still builds faster than the slow ramp for the first steps, so the body
    leans slightly away before it wraps: that lean is needed (capping the passive drive at the
    active one, measured on 12 training conditions, leaves 10 without a grasp in 120 rollouts)."""

    def build(self, x: np.ndarray) -> np.ndarray:
        x = np.array(x, np.float64)
        x[0] = x[2] = 0.0  # no swing away, no pre-curl
        return super().build(x)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return np.clip(CANONICAL_X + CANONICAL_STD * rng.standard_normal(self.dim), 0.0, 1.0)


def grasp_score(res) -> float:
    """Progress towards a grasp: wrap angle plus a bonus for enough touching links."""
    return res.metrics["wrap_deg"] + 30.0 * min(res.metrics["contact_links"], 3.0)


class GraspingExpert:
    """``Expert`` for grasping (see module docstring).

    Budget: 120 rollouts (early-stopped at a held wrap, branches of near misses included);
    co-contraction variants of a success are
    clipped at the drive limit (``SearchConfig.lift_clip``) because most grasp profiles end there.
    """

    task = Task.GRASPING

    def __init__(self, config: SearchConfig = GRASP_SEARCH):
        self.config = config.validate()
        self.last_search: SearchStats | None = None

    #: The profile family the search samples (the canonical variant overrides it).
    family_class: type[GraspProfiles] = GraspProfiles

    def profiles(self, spec: SceneSpec) -> GraspProfiles:
        from swim_demos import sim
        from swim_demos.experts import quasistatic as qsm

        target = spec.target
        qs, side, idx, gaps = qsm.target_side_gaps(target)
        touching = np.nonzero(gaps <= 0.0)[0]
        k = idx[touching[0]] if touching.size else idx[int(np.argmin(gaps))]
        tmax = sim.torque_range()[1]
        return self.family_class(side, float(abs(qs.torques[k])), tmax)

    def plan(self, spec: SceneSpec, rng: np.random.Generator, n: int = 4,
             prefix: np.ndarray | None = None) -> list[np.ndarray]:
        if spec.task is not Task.GRASPING or spec.target is None:
            raise ValueError(f"{spec.condition_id}: GraspingExpert needs a grasping spec with a target")
        self.last_search = stats = SearchStats()
        family = self.profiles(spec)
        stats.extra["tau_contact"] = family.tau_contact
        target_index = spec.target_index

        def enough_contacts(env) -> bool:
            return sum(c.object == target_index for c in env.contacts()) >= 3

        return run_search(spec, family, rng, n, grasp_score, self.config, stats,
                          check=enough_contacts, label="grasping expert", prefix=prefix)


#: The ratchet family's canonical point: the median of the parameters that grasped the first 32
#: training conditions (27 planned, 114 successes) when sampled uniformly: a 2-step onset, a ~4.5
#: mN m/step ramp to 39 % of the way from contact to the drive limit, co-contraction ~16 mN m, then
#: two cycles that ease to 67 % for 3 steps with the passive drive ~54 mN m higher and re-pull at
#: ~8 mN m/step to 64 % of the way to the limit, holding 3 steps at each level.
RATCHET_X = np.array([0.44, 0.44, 0.39, 0.52, 0.49, 0.45, 0.57, 0.59, 0.54, 0.64, 0.35, 0.49])
#: Spread of the ratchet variant's fresh samples round ``RATCHET_X`` (x units).
RATCHET_STD = 0.15
#: Most ease-and-re-pull cycles of one ratchet.
RATCHET_MAX_CYCLES = 4
#: A ratchet's longest sequence: the episode less the hold its success must survive.
RATCHET_STEPS = MAX_STEPS - GRASP_SEARCH.hold


@dataclass
class RatchetGraspProfiles(GraspProfiles):
    """A ramp, then ease-and-re-pull cycles (module docstring, ratchet variant). x in [0, 1]^12:

        x0 onset delay 0..4 steps                 x1 ramp speed (log 1..30 mN m/step)
        x2 ramp peak (contact torque .. limit)    x3 co-contraction (30 % none)
        x4 ramp shape exponent 0.6..1.8           x5 cycles 1..4
        x6 ease to 30..95 % of the level          x7 ease steps 1..4
        x8 passive rise while easing 0..0.10 N m  x9 each re-pull's share of the way to the limit
        x10 re-pull speed (log 4..30 mN m/step)   x11 hold steps at each level 1..5
    """

    dim: int = 12

    def build(self, x: np.ndarray) -> np.ndarray:
        x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
        delay = int(round(4 * x[0]))
        rate = log_range(x[1], 0.001, 0.03)
        lo = min(self.tau_contact, 0.8 * self.tmax)
        peak = lo + x[2] * (self.tmax - lo)
        co = 0.05 * gated(x[3], 0.3)
        cycles = 1 + int(round((RATCHET_MAX_CYCLES - 1) * x[5]))
        ease, ease_steps, rise = 0.3 + 0.65 * x[6], 1 + int(round(3 * x[7])), 0.10 * x[8]
        rerate, hold = log_range(x[10], 0.004, 0.03), 1 + int(round(4 * x[11]))
        steps = int(np.clip(math.ceil(peak / rate), 1, MAX_RAMP_STEPS))
        act = [np.zeros(delay), ramp(peak, steps, 0.6 + 1.2 * x[4]), np.full(hold, peak)]
        pas = [np.zeros(delay), co * np.minimum(1.0, np.arange(1, steps + 1) / 5.0), np.full(hold, co)]
        level = peak
        for _ in range(cycles):
            low, new = ease * level, level + x[9] * (self.tmax - level)
            up = int(np.clip(math.ceil(max(new - low, 1e-6) / rerate), 1, MAX_RAMP_STEPS))
            act += [np.full(ease_steps, low), ramp(new, up, 1.0, low), np.full(hold, new)]
            pas += [np.full(ease_steps, co + rise), np.linspace(co + rise, co, up), np.full(hold, co)]
            level = new
        seq = two_channel(np.concatenate(act), np.concatenate(pas), self.side)[:RATCHET_STEPS]
        return np.clip(seq, 0.0, self.tmax)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return np.clip(RATCHET_X + RATCHET_STD * rng.standard_normal(self.dim), 0.0, 1.0)


class CanonicalGraspingExpert(GraspingExpert):
    """``Expert`` for grasping whose demonstrations are consistent (module docstring, canonical
    variant): ``CanonicalGraspProfiles`` and a compact choice of the four."""

    family_class = CanonicalGraspProfiles

    def __init__(self, config: SearchConfig = replace(GRASP_SEARCH, selection="compact")):
        super().__init__(config)


#: The ratchet variant's search: the canonical one, verifying each candidate as the float32 the
#: dataset records (``SearchConfig.float32_commands``).
RATCHET_GRASP_SEARCH = replace(GRASP_SEARCH, selection="compact", float32_commands=True)


class RatchetGraspingExpert(CanonicalGraspingExpert):
    """``Expert`` for grasping whose grasps ease and re-pull (module docstring, ratchet variant):
    ``RatchetGraspProfiles`` searched and chosen as the canonical variant's."""

    family_class = RatchetGraspProfiles

    def __init__(self, config: SearchConfig = RATCHET_GRASP_SEARCH):
        super().__init__(config)


#: The robust variant's search: the canonical one, choosing the four that survive most of 8
#: perturbed replays among up to 8 successes (``SearchConfig.robust_trials``).
ROBUST_GRASP_SEARCH = replace(GRASP_SEARCH, selection="compact", robust_trials=8, robust_pool=8)


class RobustGraspingExpert(CanonicalGraspingExpert):
    """Canonical grasps chosen for a wide basin (``--expert grasping=robust``): of the successes,
    the four that still grasp when their commands are perturbed the way an imitation errs (a gain
    and correlated noise), so that the policy imitates grasps that tolerate its own error."""

    def __init__(self, config: SearchConfig = ROBUST_GRASP_SEARCH):
        super().__init__(config)


#: The pose-robust variant's search: the robust one, each of its 8 replays also turning the target by
#: N(0, 5 deg) and moving it by N(0, 2 mm) per axis. Why these: a box grasp replayed on the box turned
#: by 5 deg grasps in half the cases, by 10 deg in a third (docs/policy.md, "The expert's reach ..."), and
#: 2 mm is under a pixel of the 256 px frame; larger moves leave almost no box grasp to choose.
POSE_ROBUST_GRASP_SEARCH = replace(ROBUST_GRASP_SEARCH, robust_yaw_deg=5.0, robust_shift=0.002)


class PoseRobustGraspingExpert(CanonicalGraspingExpert):
    """Canonical grasps chosen for a wide basin in the target's pose as well as in the commands
    (``--expert grasping=pose_robust``): the policy reads a box's yaw to tens of degrees, so of the
    successes it should imitate the ones that still grasp the target turned and moved a little."""

    def __init__(self, config: SearchConfig = POSE_ROBUST_GRASP_SEARCH):
        super().__init__(config)


#: The refined variant's search: the canonical one (its first 60 rollouts), then command-space
#: refinement of the best sequences where those found no grasp (``SearchConfig.refine_after``), up to
#: 240 rollouts in all: a refined grasp is found late, and a dataset needs four distinct ones (with 120,
#: none of 10 redrawn training boxes got four; with 240, 3 of the first 5 did).
REFINED_GRASP_SEARCH = replace(GRASP_SEARCH, selection="compact", refine_after=60, max_rollouts=240)


class RefinedGraspingExpert(CanonicalGraspingExpert):
    """Canonical grasps, and where the canonical profiles find none in their first 60 rollouts,
    grasps refined from the best of them in command space (``--expert grasping=refined``). Why: the
    profile family's round loop stalls on most box faces, yet smooth perturbations of those
    sequences grasp them (docs/tasks.md), so a condition is demonstrated instead of redrawn."""

    def __init__(self, config: SearchConfig = REFINED_GRASP_SEARCH):
        super().__init__(config)
