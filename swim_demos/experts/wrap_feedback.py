"""Grasping expert with a closed-loop wrap controller: phases switched by the body's state.

Why: the profile expert (``grasping.py``) fixes its ramp, release and re-wrap times in advance,
so a profile grasps only if the tip happens to be in the right place at those times. Where the
set of grasping profiles is narrow its search accepts few rollouts, and the policy trained on
them grasps those conditions least often (docs/policy.md, "Which grasps the policy misses").
This controller reads the state each step and switches on events: it ramps the active drive
fast until the body first touches the target, slower while the wrap grows, and when the wrap
stalls short of a grasp (a tip caught on a corner) it releases to a fraction of the drive and
re-wraps, up to ``MAX_RELEASES`` times. What it reads are the simulator's own contacts and the
success check's wrap angle, so its commands stay a function of what the body does, which is
what a policy can see in its images and tendon lengths.

Parameters x in [0, 1]^10 (sampled per rollout; the diversity of the four demonstrations):

    x0 swing amplitude (passive, 40 % none)  x1 swing steps 2..8
    x2 approach rate (log 4..30 mN m/step)   x3 wrap rate (log 1..15 mN m/step)
    x4 co-contraction (30 % none)            x5 stall window 2..5 steps
    x6 release level 0..70 % of the drive    x7 release steps 1..5
    x8 re-wrap rate (log 4..20 mN m/step)    x9 stall threshold 1..6 deg per window

Each rollout stops at a grasp that survives a 3-step hold; the commands it sent are the
demonstration (replayed open-loop, the simulation is deterministic, and checked again).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from spirob.scene import SceneSpec, Task
from swim_demos.experts.base import ExpertPlanError, MAX_STEPS, SearchStats, min_distance, select_distinct
from swim_demos.experts.search import float32_top, gated, log_range

DIM = 10
MAX_RELEASES = 3
#: Steps a rollout may take (the policy's evaluation allows 100 from reset; a grasp needs fewer).
MAX_ROLLOUT_STEPS = 100
HOLD = 3
#: Share of candidates drawn near a success once one exists (the rest stay uniform: diversity).
LOCAL_SHARE = 0.5
LOCAL_STD = 0.12


@dataclass
class WrapController:
    """One parameterised controller run: ``command(wrap_deg, contact_links)`` -> (left, right)."""

    x: np.ndarray
    side: float  # +1: the target is on the left (the left drive is the active one)
    tmax: float
    active: float = 0.0
    phase: str = "free"
    releases: int = 0
    _k: int = 0
    _wraps: list[float] = field(default_factory=list)
    _peak: float = 0.0

    def __post_init__(self) -> None:
        x = np.clip(np.asarray(self.x, np.float64), 0.0, 1.0)
        if x.shape != (DIM,):
            raise ValueError(f"WrapController.x: expected {DIM} parameters, got shape {x.shape}")
        self.swing = 0.08 * gated(x[0], 0.4)
        self.swing_steps = 2 + int(round(6 * x[1]))
        self.approach_rate = log_range(x[2], 0.004, 0.03)
        self.wrap_rate = log_range(x[3], 0.001, 0.015)
        self.cocontraction = 0.05 * gated(x[4], 0.3)
        self.window = 2 + int(round(3 * x[5]))
        self.release_level = 0.7 * x[6]
        self.release_steps = 1 + int(round(4 * x[7]))
        self.rewrap_rate = log_range(x[8], 0.004, 0.02)
        self.stall_deg = 1.0 + 5.0 * x[9]
        if self.swing > 0 and self.active == 0.0:
            self.phase = "swing"

    def resume(self, command: np.ndarray, touching: bool) -> None:
        """Take over from a command already held (a correction's prefix): no torque jump."""
        a = 0 if self.side > 0 else 1
        self.active = float(command[a])
        self.phase = "wrap" if touching else "free"
        self._k = 0

    def _stalled(self) -> bool:
        w = self.window
        if len(self._wraps) <= w or self.releases >= MAX_RELEASES:
            return False
        gain = max(self._wraps[-w:]) - self._wraps[-w - 1]
        saturated = self.active >= self.tmax - 1e-9
        return gain < self.stall_deg and (saturated or (self.phase == "wrap" and self._k > 6))

    def command(self, wrap_deg: float, contact_links: int) -> np.ndarray:
        self._k += 1
        passive = self.cocontraction
        if self.phase == "swing":
            passive = self.swing
            if self._k >= self.swing_steps:
                self.phase, self._k = "free", 0
        elif self.phase == "free":
            self.active = min(self.tmax, self.active + self.approach_rate)
            if contact_links >= 1 or wrap_deg > 60.0:
                self.phase, self._k = "wrap", 0
        elif self.phase in ("wrap", "rewrap"):
            rate = self.wrap_rate if self.phase == "wrap" else self.rewrap_rate
            self.active = min(self.tmax, self.active + rate)
            self._wraps.append(wrap_deg)
            if self._stalled():
                self.phase, self._k, self._peak = "release", 0, self.active
                self.releases += 1
        elif self.phase == "release":
            self.active = self.release_level * self._peak
            if self._k >= self.release_steps:
                self.phase, self._k, self._wraps = "rewrap", 0, []
        u = (self.active, passive) if self.side > 0 else (passive, self.active)
        # float32 values: the recorded demonstration is float32 and must replay to the same state
        return np.clip(np.asarray(u, np.float32), 0.0, np.float32(self.tmax)).astype(np.float64)


def rollout(env, spec: SceneSpec, ctrl: WrapController, prefix: np.ndarray | None = None
            ) -> tuple[np.ndarray | None, float]:
    """Run ``ctrl`` from reset (after ``prefix``); (the verified commands or None, best score)."""
    from spirob.success import evaluate

    env.reset(spec)
    cmds: list[np.ndarray] = []
    if prefix is not None:
        for u in np.asarray(prefix, np.float64):
            env.step(u)
            cmds.append(u)
        ctrl.resume(cmds[-1], bool(env.body_state().target_contacts.any()))
    wrap, links, best = 0.0, 0, -np.inf
    limit = min(len(cmds) + MAX_ROLLOUT_STEPS, MAX_STEPS - HOLD)
    while len(cmds) < limit:
        u = ctrl.command(wrap, links)
        env.step(u)
        cmds.append(u)
        state = env.body_state()
        links = int(np.count_nonzero(state.target_contacts))
        if links == 0 and wrap < 1.0:
            continue  # nothing to measure before the body reaches the target
        res = evaluate(spec, state)
        wrap = res.metrics["wrap_deg"]
        best = max(best, wrap + 30.0 * min(links, 3))
        if res.success:
            snap = env.snapshot()
            for _ in range(HOLD):
                env.step(u)
            if evaluate(spec, env.body_state()).success:
                return np.asarray(cmds + [u] * HOLD), best
            env.restore(snap)
    return None, best


@dataclass
class FeedbackGraspingExpert:
    """``Expert`` for grasping with the closed-loop wrap controller (module docstring).

    Budget: ``max_rollouts`` controller runs per condition, half of them near a success once
    one exists; ``n`` mutually distinct successes are chosen greedily.
    """

    max_rollouts: int = 120
    task: Task = Task.GRASPING
    last_search: SearchStats | None = None

    def plan(self, spec: SceneSpec, rng: np.random.Generator, n: int = 4,
             prefix: np.ndarray | None = None) -> list[np.ndarray]:
        from swim_demos import sim
        from swim_demos.experts import quasistatic as qsm

        if spec.task is not Task.GRASPING or spec.target is None:
            raise ValueError(f"{spec.condition_id}: FeedbackGraspingExpert needs a grasping spec with a target")
        if prefix is not None and not 1 <= len(prefix) < MAX_STEPS - HOLD:
            raise ValueError(f"prefix: needs 1..{MAX_STEPS - HOLD - 1} steps, got {len(prefix)}")
        self.last_search = stats = SearchStats()
        t0 = time.perf_counter()
        _, side, _, _ = qsm.target_side_gaps(spec.target)
        env = sim.physics_env()
        tmin, tmax = sim.torque_range(env)
        top = float32_top(tmin, tmax)
        thr = min_distance(tmax, tmin)
        pool: list[np.ndarray] = []
        params: list[np.ndarray] = []
        best = -np.inf
        chosen = None
        while stats.rollouts < self.max_rollouts:
            if params and rng.random() < LOCAL_SHARE:
                x = np.clip(params[int(rng.integers(len(params)))] + rng.normal(0.0, LOCAL_STD, DIM), 0.0, 1.0)
            else:
                x = rng.random(DIM)
            seq, score = rollout(env, spec, WrapController(x, side, top), prefix)
            stats.rollouts += 1
            best = max(best, score)
            if seq is None:
                continue
            stats.accepted += 1
            pool.append(seq)
            params.append(x)
            if len(pool) >= n:
                chosen = select_distinct(pool, n, thr)
                if chosen is not None:
                    break
        stats.seconds = time.perf_counter() - t0
        stats.extra.update({"best_score": float(best), "successes": len(pool), "controller": "wrap_feedback"})
        if chosen is None:
            raise ExpertPlanError(
                f"{spec.condition_id}: feedback grasping expert found {len(pool)} successful sequences in "
                f"{stats.rollouts} rollouts (best score {best:.3g}) but not {n} mutually distinct ones")
        return [pool[i].astype(np.float32) for i in chosen]
