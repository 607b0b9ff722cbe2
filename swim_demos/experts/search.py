"""Shared sampling search for the experts: parametric profiles, verified rollouts, CEM, variants.

A *profile family* maps a parameter vector x in [0, 1]^d to a (T, 2) torque sequence. The search
samples x, rolls each sequence out in the render-free env, keeps the ones whose final state passes
``spirob.success.evaluate`` and, until ``n`` mutually distinct successes exist, spends the rest of
its budget on (1) local perturbations and co-contraction variants of successes (cheap: near a
success most neighbours succeed, and adding the same tension to both tendons leaves the net moment
and hence the shape unchanged while the command differs), or (2) while nothing succeeded yet, a
cross-entropy update towards the best-scoring candidates.

``early_stop`` ends a candidate at the first step whose state passes the check *and still passes
after holding that command for ``hold`` more steps*; the returned sequence is exactly that prefix
plus the hold, so the generator's replay from reset ends in the verified state.

Branching (``SearchConfig.branch_min_score``): a failed rollout that came close (best score at
least that) is continued from its best step with the family's ``tails(command)``: each tail is
appended to the prefix up to that step and verified as a new candidate from reset. A wrap that
stalls (a caught tip) or only passes transiently gets its release / hold-harder continuation at
the moment it stalled rather than at a time fixed in advance by the profile.

Robust choice (``SearchConfig.robust_trials``): the policy that imitates a demonstration never sends
exactly its commands, so a grasp that holds only for those exact torques teaches a narrow target.
With ``robust_trials`` = K the search goes on until ``robust_pool`` successes exist (or its budget
ends), replays each of them K times with the same K perturbations (a per-replay gain on both drives
and AR(1) noise per step, held ``robust_extend`` steps longer), and chooses the ``n`` demonstrations
that grasp in most of those replays, as alike as the threshold allows among equally robust ones.
The replays are judged like any candidate but do not count against ``max_rollouts``. With
``robust_yaw_deg`` / ``robust_shift`` each replay also turns and moves the target a little (the
policy sees a 4-px box at 112 px and cannot read its yaw to a few degrees, while a box grasp
replayed on the box turned by 10 deg grasps in a third of the cases: docs/policy.md, "The expert's
reach bounds the policy's grasps"), so the choice favours grasps that tolerate a pose read wrong.

Command-space refinement (``SearchConfig.refine_after``): a profile family is a small set of shapes
of torque over time; where none of them grasps (most box poses: the round loop stalls on a face),
a sequence a little off the family often does. Once ``refine_after`` rollouts found no success,
the search perturbs the best-scoring sequences so far with smooth noise (a few knots per drive,
interpolated) and keeps the best as parents: an elitist search over the commands themselves.
Measured on the 13 test boxes the canonical search misses: see docs/tasks.md.

Continuing from a state (``run_search(..., prefix=)``): every candidate starts with the same
``prefix`` of commands (what a policy executed, say) and goes on with a profile whose first
``CONTINUATION_BLEND`` steps are blended from the prefix's last command, so the expert plans from
the state the prefix leads to without a torque jump there. Candidates are still rolled out and
verified from reset (the simulation is deterministic), so the accepted sequence is prefix + plan.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from spirob.scene import SceneSpecError
from swim_demos.experts.base import (ExpertPlanError, MAX_STEPS, SearchStats, distance_matrix, greedy_select,
                                    min_distance, pad_to, select_compact, select_distinct)


#: ``SearchConfig.selection``: how the ``n`` demonstrations are chosen among the successes.
SELECTIONS = {"diverse": select_distinct, "compact": select_compact}
#: Steps over which a continuation moves from the prefix's last command onto its profile.
CONTINUATION_BLEND = 3


class ProfileFamily(Protocol):
    """Parametric torque profiles of one expert.

    Optional: ``sample(rng) -> x``, where fresh samples come from (default: uniform on [0, 1]^dim;
    a family with a canonical profile samples near it), and ``tails`` (below).
    """

    dim: int

    def build(self, x: np.ndarray) -> np.ndarray:
        """(T, 2) absolute torques for parameters ``x`` in [0, 1]^dim."""
        ...

    # optional: ``tails(command) -> list[np.ndarray]`` continuations for branching (see module doc)


@dataclass(frozen=True)
class SearchConfig:
    """Budget and search shape (validated: bad values name the field)."""

    batch: int = 8  # candidates per round
    max_rollouts: int = 96
    elite_frac: float = 0.25  # CEM elite fraction
    cem_min_std: float = 0.08
    local_std: float = 0.12  # perturbation size around successes (in x units)
    cocontraction_steps: tuple[float, ...] = (0.012, 0.024, 0.036)  # N m added to both drives
    early_stop: bool = True
    hold: int = 3  # steps the success must survive (early stop)
    #: Co-contraction variants whose lifted drive would pass torque_max are clipped there (and
    #: verified like every candidate) instead of dropped. Grasp ramps end at the drive limit, so
    #: without this a success near the limit has no co-contraction variants at all.
    lift_clip: bool = False
    #: Branch near misses (see module doc): a failed rollout whose best score reaches this is
    #: continued from its best step with ``family.tails``; None = off.
    branch_min_score: float | None = None
    #: At most this many near misses are branched per search (each costs len(tails) rollouts).
    branch_sources: int = 3
    #: How the ``n`` demonstrations are chosen among the successes: "diverse" (farthest apart,
    #: ``select_distinct``) or "compact" (as alike as the distinctness threshold allows,
    #: ``select_compact``).
    selection: str = "diverse"
    #: Perturbed replays per success for the robust choice (module doc); 0 = off.
    robust_trials: int = 0
    #: Successes collected before choosing by robustness (fewer if the budget ends first).
    robust_pool: int = 8
    #: Perturbations: the per-step noise's std (N m, AR(1) with ``robust_rho``) and the std of a
    #: gain on both drives per replay; replays hold the last command ``robust_extend`` steps longer.
    #: The defaults: about the shipped policy's distance from its nearest demonstration (12-13 mN m
    #: per step, docs/policy.md "A sixteenth lever").
    robust_noise: float = 0.008
    robust_rho: float = 0.8
    robust_gain: float = 0.05
    robust_extend: int = 10
    #: Pose perturbations of the robust replays (module doc): the std of a turn of the target
    #: about its centre (deg) and of a shift of it on the table (m, each axis); 0 = the pose as is.
    robust_yaw_deg: float = 0.0
    robust_shift: float = 0.0
    #: Command-space refinement (module doc): once this many rollouts found no success, new
    #: candidates are the best-scoring sequences so far plus smooth noise (``knot_noise``: ``refine_std``
    #: N m at ``refine_knots`` knots over ``refine_length`` steps, parents the ``refine_parents``
    #: best), and a refined success's local variants are its own smaller perturbations. None = off.
    refine_after: int | None = None
    refine_std: float = 0.03
    refine_knots: int = 10
    refine_length: int = 80
    refine_parents: int = 4
    #: Round every candidate to float32 before its rollout, so that what succeeds is the very sequence
    #: the dataset records (``run_search`` returns float32). Off for the experts whose datasets were made
    #: without it (their searches stay reproducible); the ratchet expert needs it: one of its cylinder
    #: grasps held with the float64 torques and stalled at 189 deg once they were rounded.
    float32_commands: bool = False

    def validate(self) -> "SearchConfig":
        for name in ("batch", "max_rollouts", "hold"):
            if getattr(self, name) < 1:
                raise ValueError(f"SearchConfig.{name}: must be >= 1, got {getattr(self, name)}")
        if not 0 < self.elite_frac <= 1:
            raise ValueError(f"SearchConfig.elite_frac: must be in (0, 1], got {self.elite_frac}")
        if self.local_std <= 0 or self.cem_min_std <= 0:
            raise ValueError("SearchConfig.local_std / cem_min_std: must be > 0")
        if self.branch_sources < 0:
            raise ValueError(f"SearchConfig.branch_sources: must be >= 0, got {self.branch_sources}")
        if self.robust_trials < 0:
            raise ValueError(f"SearchConfig.robust_trials: must be >= 0, got {self.robust_trials}")
        if self.robust_trials and self.robust_pool < 1:
            raise ValueError(f"SearchConfig.robust_pool: must be >= 1, got {self.robust_pool}")
        if self.robust_noise < 0 or self.robust_gain < 0 or not 0 <= self.robust_rho < 1:
            raise ValueError("SearchConfig.robust_noise / robust_gain: must be >= 0, robust_rho in [0, 1)")
        if self.robust_yaw_deg < 0 or self.robust_shift < 0:
            raise ValueError("SearchConfig.robust_yaw_deg / robust_shift: must be >= 0, got "
                             f"{self.robust_yaw_deg} / {self.robust_shift}")
        if self.refine_after is not None and not 0 <= self.refine_after < self.max_rollouts:
            raise ValueError(f"SearchConfig.refine_after: must be in [0, max_rollouts), got {self.refine_after}")
        if self.refine_std <= 0 or self.refine_knots < 2 or self.refine_parents < 1:
            raise ValueError("SearchConfig.refine_std: must be > 0, refine_knots >= 2, refine_parents >= 1")
        if not self.hold < self.refine_length <= MAX_STEPS - self.hold:
            raise ValueError(f"SearchConfig.refine_length: must be in ({self.hold}, {MAX_STEPS - self.hold}], "
                             f"got {self.refine_length}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"SearchConfig.selection: must be one of {', '.join(SELECTIONS)}, got {self.selection!r}")
        return self


def continue_after(prefix: np.ndarray, tail: np.ndarray, blend: int = CONTINUATION_BLEND) -> np.ndarray:
    """``prefix`` then ``tail``, the tail's first ``blend`` steps moved from the prefix's last
    command towards it linearly (at most ``MAX_STEPS`` steps in all)."""
    prefix = np.asarray(prefix, np.float64).reshape(-1, 2)
    tail = np.asarray(tail, np.float64).copy()
    k = min(blend, len(tail))
    w = (np.arange(1, k + 1) / (blend + 1))[:, None]
    tail[:k] = (1 - w) * prefix[-1] + w * tail[:k]
    return np.concatenate([prefix, tail])[:MAX_STEPS]


@dataclass
class Continuation:
    """A profile family whose sequences all begin with ``prefix`` (see the module doc)."""

    base: Any
    prefix: np.ndarray  # (t, 2) commands already executed
    blend: int = CONTINUATION_BLEND

    def __post_init__(self) -> None:
        self.prefix = np.asarray(self.prefix, np.float64).reshape(-1, 2)
        if not 1 <= len(self.prefix) < MAX_STEPS:
            raise ValueError(f"prefix: needs 1..{MAX_STEPS - 1} steps, got {len(self.prefix)}")
        self.dim = self.base.dim

    def build(self, x: np.ndarray) -> np.ndarray:
        return continue_after(self.prefix, self.base.build(x), self.blend)

    @property
    def tails(self):
        return getattr(self.base, "tails", None)  # appended at a near miss's own best step

    @property
    def sample(self):
        return getattr(self.base, "sample", None)  # the base family's prior, if it has one


@dataclass
class Candidate:
    x: np.ndarray | None  # profile parameters (None for a co-contraction variant)
    commands: np.ndarray  # what was (or will be) rolled out
    score: float = -np.inf
    accepted: np.ndarray | None = None  # the verified sequence (prefix + hold) if successful
    origin: str = "sample"
    best_step: int = -1  # step of the best score seen (where a branch continues)


def knot_noise(seq: np.ndarray, rng: np.random.Generator, std: float, knots: int, length: int,
               keep: int = 0) -> np.ndarray:
    """``seq`` held at its last command (or cut) to ``length`` steps, plus a smooth perturbation:
    independent N(0, ``std``) offsets per drive at ``knots`` evenly spaced steps, interpolated
    linearly in between (unclipped: the search clips every candidate to the drive range). The first
    ``keep`` steps (a fixed prefix: what a policy already executed) stay as they are."""
    seq = pad_to(np.asarray(seq, np.float64).reshape(-1, 2), length)
    at = np.linspace(0, length - 1, knots)
    offsets = rng.normal(0.0, std, (knots, 2))
    steps = np.arange(length)
    noise = np.stack([np.interp(steps, at, offsets[:, c]) for c in range(2)], axis=1)
    noise[:keep] = 0.0
    return seq + noise


def _refined(cfg: SearchConfig, parent: np.ndarray, rng: np.random.Generator, std: float, keep: int
             ) -> Candidate:
    length = max(cfg.refine_length, keep + cfg.hold + 1)  # a continuation plans on past its prefix
    return Candidate(None, knot_noise(parent, rng, std, cfg.refine_knots, min(length, MAX_STEPS - cfg.hold), keep),
                     origin="refine")


def _lift(seq: np.ndarray, delta: float, tmax: float, clip: bool = False) -> np.ndarray | None:
    """Both drives + delta (None if that leaves the range: the net moment would change), or
    clipped to ``tmax`` with ``clip`` (the moment then drops a little where a drive saturates)."""
    out = np.asarray(seq, np.float64) + delta
    if clip:
        return np.minimum(out, tmax)
    return None if out.max() > tmax + 1e-12 else out


def rollout(env: Any, spec: Any, commands: np.ndarray, score_fn: Callable[[Any], float],
            early_stop: bool, hold: int, check: Callable[[Any], bool] | None = None, start: int = 0
            ) -> tuple[np.ndarray | None, float, int]:
    """Roll ``commands`` out from reset; (verified sequence or None, best score seen, its step).

    ``check(env)`` is a cheap precondition (e.g. enough contacts) before the full success check.
    Steps before ``start`` (a fixed prefix) are simulated but neither scored nor accepted.
    """
    from spirob.success import evaluate

    cmds = np.asarray(commands, np.float64)
    env.reset(spec)
    best, best_t = -np.inf, -1
    T = len(cmds)
    for t in range(T):
        env.step(cmds[t])
        last = t == T - 1
        if t < start or not (early_stop or last):
            continue
        if check is not None and not last and not check(env):
            continue
        res = evaluate(spec, env.body_state())
        score = score_fn(res)
        if score > best:
            best, best_t = score, t
        if not res.success:
            continue
        if last and not early_stop:
            return cmds.copy(), best, best_t
        # success: it must survive holding this command for `hold` steps
        snap = env.snapshot()
        for _ in range(hold):
            env.step(cmds[t])
        res2 = evaluate(spec, env.body_state())
        if res2.success and t + 1 + hold <= MAX_STEPS:
            return np.concatenate([cmds[: t + 1], np.repeat(cmds[t: t + 1], hold, axis=0)]), best, best_t
        env.restore(snap)
    return None, best, best_t


def run_search(spec: Any, family: ProfileFamily, rng: np.random.Generator, n: int,
               score_fn: Callable[[Any], float], cfg: SearchConfig, stats: SearchStats,
               check: Callable[[Any], bool] | None = None, label: str = "expert",
               prefix: np.ndarray | None = None) -> list[np.ndarray]:
    """``n`` distinct verified sequences for ``spec`` or ``ExpertPlanError`` (see module doc).

    ``stats`` is filled in place (also when the search fails) for the acceptance summary.
    ``prefix``: plan on from the state these commands lead to (every sequence starts with them,
    and is accepted only if its success comes after them).
    """
    from swim_demos import sim

    cfg.validate()
    start = 0
    if prefix is not None:
        family = Continuation(family, prefix)
        start = len(family.prefix)
    t0 = time.perf_counter()
    env = sim.physics_env()
    tmin, tmax = sim.torque_range(env)
    thr = min_distance(tmax, tmin)
    top = float32_top(tmin, tmax)
    mean, std = np.full(family.dim, 0.5), np.full(family.dim, 0.5)
    history: list[Candidate] = []
    pool: list[Candidate] = []
    lifted: set[int] = set()
    chosen = None
    best_score = -np.inf
    branches: list[Candidate] = []  # queued continuations of near misses (run first)
    n_sources = 0
    tails = getattr(family, "tails", None)
    fresh = getattr(family, "sample", None) or (lambda r: r.random(family.dim))
    select = SELECTIONS[cfg.selection]
    while stats.rollouts < cfg.max_rollouts:
        batch: list[Candidate] = branches[: cfg.batch]  # near-miss continuations go first
        del branches[: cfg.batch]
        if batch:
            pass  # a whole batch of branches; sampling resumes when the queue is empty
        elif pool:
            # exploit: co-contraction variants of each success once, then local perturbations
            for i, c in enumerate(pool):
                if i in lifted or c.origin == "cocontraction":
                    continue
                lifted.add(i)
                for d in cfg.cocontraction_steps:
                    seq = _lift(c.accepted, d, top, cfg.lift_clip)
                    if seq is not None:
                        batch.append(Candidate(None, seq, origin="cocontraction"))
                break
            while len(batch) < cfg.batch // 2:  # fresh samples keep the pool diverse
                x = fresh(rng)
                batch.append(Candidate(x, family.build(x)))
            while len(batch) < cfg.batch:
                src = pool[int(rng.integers(len(pool)))]
                if src.origin == "refine":  # no profile parameters: perturb its commands, less
                    batch.append(_refined(cfg, src.commands, rng, cfg.refine_std / 2, start))
                    continue
                base = src.x if src.x is not None else mean
                x = np.clip(base + rng.normal(0, cfg.local_std, family.dim), 0, 1)
                batch.append(Candidate(x, family.build(x), origin="local"))
        elif cfg.refine_after is not None and stats.rollouts >= cfg.refine_after:
            # the profiles found nothing: refine the best-scoring sequences in command space
            parents = sorted(history, key=lambda c: -c.score)[: cfg.refine_parents]
            for _ in range(cfg.batch):
                parent = parents[int(rng.integers(len(parents)))]
                batch.append(_refined(cfg, parent.commands, rng, cfg.refine_std, start))
        else:
            for _ in range(cfg.batch):
                x = np.clip(mean + std * rng.standard_normal(family.dim), 0, 1) if history \
                    else fresh(rng)
                batch.append(Candidate(x, family.build(x)))
        for c in batch:
            if stats.rollouts >= cfg.max_rollouts:
                break
            c.commands = np.clip(c.commands, tmin, top)
            if cfg.float32_commands:
                c.commands = c.commands.astype(np.float32).astype(np.float64)
            stats.rollouts += 1
            c.accepted, c.score, c.best_step = rollout(env, spec, c.commands, score_fn, cfg.early_stop,
                                                       cfg.hold, check, start=start)
            best_score = max(best_score, c.score)
            history.append(c)
            if c.accepted is not None:
                stats.accepted += 1
                pool.append(c)
            elif (tails is not None and cfg.branch_min_score is not None and c.origin != "branch"
                  and c.score >= cfg.branch_min_score and n_sources < cfg.branch_sources
                  and c.best_step >= 0):
                n_sources += 1
                prefix = c.commands[: c.best_step + 1]
                for tail in tails(np.asarray(c.commands[c.best_step], np.float64)):
                    seq = np.concatenate([prefix, np.asarray(tail, np.float64)])[: MAX_STEPS - cfg.hold]
                    branches.append(Candidate(None, seq, origin="branch"))
        if cfg.robust_trials and len(pool) < max(n, cfg.robust_pool):
            pass  # the robust choice wants a larger pool while the budget lasts
        elif len(pool) >= n:
            chosen = select([c.accepted for c in pool], n, thr)
            if chosen is not None:
                break
        if not pool:  # CEM update on the scored candidates
            scored = [c for c in history if c.x is not None]
            k = max(2, int(round(cfg.elite_frac * len(scored))))
            elite = np.array([c.x for c in sorted(scored, key=lambda c: -c.score)[:k]])
            mean = elite.mean(axis=0)
            std = np.maximum(elite.std(axis=0), cfg.cem_min_std)
    if cfg.robust_trials and len(pool) >= n:
        seqs = [c.accepted for c in pool]
        rates = robustness(seqs, env, spec, score_fn, cfg, rng, check, start, (tmin, top), stats)
        robust = select_robust(seqs, rates, n, thr)
        chosen = robust if robust is not None else select(seqs, n, thr)
        if chosen is not None:
            stats.extra.update({"robust_pool": len(pool), "robust_pool_mean": float(np.mean(rates)),
                                "robust_chosen_mean": float(np.mean(rates[chosen]))})
    stats.seconds = time.perf_counter() - t0
    stats.extra.update({"best_score": float(best_score), "successes": len(pool),
                   "from_cocontraction": sum(c.origin == "cocontraction" for c in pool),
                   "from_branch": sum(c.origin == "branch" for c in pool), "branched": n_sources,
                   "from_refine": sum(c.origin == "refine" for c in pool)})
    if chosen is None:
        raise ExpertPlanError(
            f"{spec.condition_id}: {label} found {len(pool)} successful sequences in {stats.rollouts} "
            f"rollouts (best score {best_score:.3g}) but not {n} mutually distinct ones")
    return [pool[i].accepted.astype(np.float32) for i in chosen]


def perturbations(cfg: SearchConfig, rng: np.random.Generator, steps: int = MAX_STEPS
                  ) -> list[tuple[float, np.ndarray]]:
    """``robust_trials`` (gain, (steps, 2) AR(1) noise) pairs: the same ones for every success."""
    out = []
    scale = cfg.robust_noise * np.sqrt(1 - cfg.robust_rho ** 2)
    for _ in range(cfg.robust_trials):
        gain = 1.0 + cfg.robust_gain * float(rng.standard_normal())
        eps = rng.standard_normal((steps, 2))
        noise = np.zeros((steps, 2))
        noise[0] = cfg.robust_noise * eps[0]
        for t in range(1, steps):
            noise[t] = cfg.robust_rho * noise[t - 1] + scale * eps[t]
        out.append((gain, noise))
    return out


def pose_perturbations(cfg: SearchConfig, rng: np.random.Generator, k: int
                       ) -> list[tuple[float, float, float]]:
    """``k`` (turn in rad, dx, dy in m) moves of the target, the same for every success; none
    drawn (and the rng untouched) when both stds are 0, so the command-only choice is unchanged."""
    if cfg.robust_yaw_deg == 0 and cfg.robust_shift == 0:
        return [(0.0, 0.0, 0.0)] * k
    z = rng.standard_normal((k, 3))
    return [(float(np.radians(cfg.robust_yaw_deg) * a), float(cfg.robust_shift * b), float(cfg.robust_shift * c))
            for a, b, c in z]


def held_longer(seq: np.ndarray, extend: int) -> np.ndarray:
    """``seq`` (float64) with its last command held ``extend`` steps longer, at most ``MAX_STEPS``."""
    seq = np.asarray(seq, np.float64)
    return np.concatenate([seq, np.repeat(seq[-1:], extend, axis=0)])[:MAX_STEPS]


def perturbed(cmds: np.ndarray, gain: float, noise: np.ndarray, limits: tuple[float, float],
              start: int = 0) -> np.ndarray:
    """A copy of ``cmds`` whose steps from ``start`` on are scaled by ``gain`` with ``noise`` added
    (one of ``perturbations``' draws) and clipped to the drive ``limits``."""
    out = cmds.copy()
    out[start:] = np.clip(gain * out[start:] + noise[start:len(out)], *limits)
    return out


def robustness(seqs: list[np.ndarray], env: Any, spec: Any, score_fn: Callable[[Any], float],
               cfg: SearchConfig, rng: np.random.Generator, check: Callable[[Any], bool] | None,
               start: int, limits: tuple[float, float], stats: SearchStats) -> np.ndarray:
    """Share of the perturbed replays (module doc) in which each sequence still succeeds."""
    lo, hi = limits
    draws = perturbations(cfg, rng)
    specs = []
    for pose in pose_perturbations(cfg, rng, len(draws)):
        try:
            specs.append(spec.with_target_moved(*pose))
        except SceneSpecError:  # moved into the body or another object: replay the pose as is
            specs.append(spec)
            stats.extra["pose_invalid"] = stats.extra.get("pose_invalid", 0) + 1
    rates = np.zeros(len(seqs))
    for i, seq in enumerate(seqs):
        longer = held_longer(seq, cfg.robust_extend)
        wins = 0
        for (gain, noise), moved in zip(draws, specs):
            cmds = perturbed(longer, gain, noise, (lo, hi), start)
            ok, _, _ = rollout(env, moved, cmds, score_fn, True, cfg.hold, check, start=start)
            wins += ok is not None
        rates[i] = wins / len(draws)
    stats.extra["robust_rollouts"] = len(seqs) * len(draws)
    return rates


def select_robust(candidates: list[np.ndarray], rates: np.ndarray, n: int, threshold: float
                  ) -> list[int] | None:
    """``n`` candidates with all pairwise distances >= threshold, the most robust first.

    Greedy: start from the most robust (the earliest among ties); then add, among those still
    ``threshold`` from every chosen one, the most robust, ties broken by the smallest farthest
    distance to the chosen ones (as ``select_compact``). None if no such subset is found."""
    if len(candidates) < n:
        return None
    order = sorted(range(len(candidates)), key=lambda k: (-rates[k], k))
    return greedy_select(distance_matrix(candidates), n, threshold, order,
                         lambda k, near: (-rates[k], near.max()))


# ----- profile primitives ------------------------------------------------------------------------

def float32_top(tmin: float, tmax: float) -> float:
    """The largest float32 inside [tmin, tmax]: sequences are returned as float32, and a command at
    exactly torque_max (0.15 -> 0.15000001) would fail the env's range check on replay."""
    top32 = np.float32(tmax)
    return float(top32) if float(top32) <= tmax else float(np.nextafter(top32, np.float32(tmin)))


def ramp(peak: float, steps: int, gamma: float = 1.0, start: float = 0.0) -> np.ndarray:
    """``steps`` values rising from ``start`` to ``peak`` along (k/steps)^gamma (last = peak)."""
    steps = max(1, int(steps))
    s = (np.arange(1, steps + 1) / steps) ** gamma
    return start + (peak - start) * s


def two_channel(active: np.ndarray, passive: np.ndarray, side: float) -> np.ndarray:
    """Stack (active, passive) into (left, right) for a target on the ``side`` (> 0 = left)."""
    a, p = np.asarray(active, float), np.asarray(passive, float)
    return np.stack([a, p], axis=1) if side > 0 else np.stack([p, a], axis=1)


def log_range(u: float, lo: float, hi: float) -> float:
    """``lo`` .. ``hi`` on a log scale as ``u`` goes 0 .. 1 (rates and speeds of the profiles)."""
    return math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))


def gated(u: float, threshold: float) -> float:
    """0 for u below ``threshold``, then linear to 1: lets one parameter switch a feature off."""
    return max(0.0, (u - threshold) / (1.0 - threshold))
