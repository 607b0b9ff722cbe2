"""The expert interface: what a demonstration expert must implement, and how it is judged.

An expert turns one training condition (a ``SceneSpec``) into ``n`` command sequences, each an
array (T_i, 2) of absolute motor torques [left drive, right drive] in N m, held 0.1 s each.
Contract (checked by ``check_plan`` before anything is recorded):

* every sequence, rolled out from ``env.reset(spec)`` without rendering, ends in a state that
  ``spirob.success.evaluate(spec, state)`` accepts (the generator replays it *with* rendering and
  checks again, so the expert must only use the public env API and be deterministic in ``rng``);
* values are finite and inside the model's torque range; 1 <= T_i <= ``MAX_STEPS``;
* the sequences are mutually distinct: ``min_pairwise_distance`` >= ``min_distance(torque_max)``;
* all randomness comes from ``rng`` (the generator derives it from the base seed and the
  condition id), so a run is reproducible;
* ``plan`` raises ``ExpertPlanError`` when it cannot find ``n`` such sequences within its budget;
* after each ``plan`` call, ``last_search`` describes the search (rollouts tried / accepted,
  seconds) for the acceptance-rate summary.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from spirob.scene import SceneSpec, Task

#: Longest allowed command sequence (steps of 0.1 s).
MAX_STEPS = 200
#: Distinctness threshold as a fraction of the torque range (mean per-step L2 distance).
DISTINCT_FRACTION = 0.08


class ExpertPlanError(RuntimeError):
    """The expert could not find the requested number of distinct successful sequences."""


class ExpertUnavailable(LookupError):
    """No expert is implemented for a task yet."""


@dataclass
class SearchStats:
    """What one ``plan`` call cost; summed by the generator into acceptance rates."""

    rollouts: int = 0  # candidate sequences simulated
    accepted: int = 0  # of those, how many passed the success check
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def acceptance_rate(self) -> float:
        return self.accepted / self.rollouts if self.rollouts else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "acceptance_rate": self.acceptance_rate}


@runtime_checkable
class Expert(Protocol):
    """A demonstration expert for one task (see the module docstring for the contract)."""

    task: Task
    last_search: SearchStats | None

    def plan(self, spec: SceneSpec, rng: np.random.Generator, n: int = 4,
             prefix: np.ndarray | None = None) -> list[np.ndarray]:
        """``n`` distinct command sequences (T_i, 2), each verified successful for ``spec``;
        with ``prefix`` (t, 2) each begins with those commands and plans on from the state they
        lead to (corrective demonstrations: ``swim_demos.corrections``)."""
        ...


# ----- distinctness ----------------------------------------------------------------------------

def pad_to(seq: np.ndarray, length: int) -> np.ndarray:
    """Extend a (T, 2) sequence to ``length`` steps by holding its last command."""
    seq = np.asarray(seq, np.float64)
    if len(seq) >= length:
        return seq[:length]
    return np.concatenate([seq, np.repeat(seq[-1:], length - len(seq), axis=0)])


def sequence_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean per-step Euclidean distance (N m) after padding the shorter one with its last command.

    Padding by holding matches what the robot does after a sequence ends, so two sequences that
    differ only in how long they hold the same final torque count as (nearly) equal.
    """
    n = max(len(a), len(b))
    return float(np.linalg.norm(pad_to(a, n) - pad_to(b, n), axis=1).mean())


def min_pairwise_distance(seqs: list[np.ndarray]) -> float:
    """Smallest ``sequence_distance`` over all pairs (inf for fewer than 2 sequences)."""
    best = float("inf")
    for i in range(len(seqs)):
        for j in range(i + 1, len(seqs)):
            best = min(best, sequence_distance(seqs[i], seqs[j]))
    return best


def min_distance(torque_max: float, torque_min: float = 0.0) -> float:
    """The distinctness threshold in N m for a model's torque range."""
    return DISTINCT_FRACTION * (torque_max - torque_min)


def distance_matrix(candidates: list[np.ndarray]) -> np.ndarray:
    """Symmetric (m, m) ``sequence_distance`` between every pair of candidates."""
    m = len(candidates)
    dist = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            dist[i, j] = dist[j, i] = sequence_distance(candidates[i], candidates[j])
    return dist


def select_distinct(candidates: list[np.ndarray], n: int, threshold: float,
                    rng: np.random.Generator | None = None) -> list[int] | None:
    """Greedy farthest-point choice of ``n`` candidates with all pairwise distances >= threshold.

    Returns indices into ``candidates`` or None if no such subset was found greedily. Experts use
    it to turn a pool of successful rollouts into a diverse set.
    """
    if len(candidates) < n:
        return None
    m = len(candidates)
    dist = distance_matrix(candidates)
    starts = list(range(m)) if rng is None else list(rng.permutation(m))
    for start in starts[: min(m, 8)]:
        chosen = [int(start)]
        while len(chosen) < n:
            d = dist[:, chosen].min(axis=1)
            d[chosen] = -1
            k = int(np.argmax(d))
            if d[k] < threshold:
                break
            chosen.append(k)
        if len(chosen) == n:
            return chosen
    return None


def select_compact(candidates: list[np.ndarray], n: int, threshold: float) -> list[int] | None:
    """``n`` candidates with all pairwise distances >= threshold, as *alike* as that allows.

    Starting from the earliest candidates (a search that samples near a canonical profile finds
    those first), each step adds the candidate whose farthest distance to the chosen ones is
    smallest among those still ``threshold`` from all of them. The opposite of
    ``select_distinct``: demonstrations of one condition that differ only as much as they must.
    Returns indices into ``candidates`` or None if no such subset was found greedily.
    """
    if len(candidates) < n:
        return None
    return greedy_select(distance_matrix(candidates), n, threshold, range(len(candidates)),
                         lambda k, near: near.max())


def greedy_select(dist: np.ndarray, n: int, threshold: float, starts: Any,
                  rank: Callable[[int, np.ndarray], Any]) -> list[int] | None:
    """Grow a set of ``n`` from each of the first 8 ``starts`` in turn: at each step add, among the
    candidates ``threshold`` from every chosen one, the one ``rank(k, distances to the chosen)``
    puts first. The first set that reaches ``n`` wins; None if none does."""
    m = len(dist)
    for start in list(starts)[:8]:
        chosen = [start]
        while len(chosen) < n:
            near = dist[:, chosen]
            ok = [k for k in range(m) if k not in chosen and near[k].min() >= threshold]
            if not ok:
                break
            chosen.append(min(ok, key=lambda k: rank(k, near[k])))
        if len(chosen) == n:
            return chosen
    return None


def check_plan(seqs: list[np.ndarray], n: int, torque_min: float, torque_max: float,
               where: str = "expert plan") -> float:
    """Validate an expert's output against the contract (not success: that needs a rollout).

    Returns the min pairwise distance; raises ``ExpertPlanError`` naming the broken rule.
    """
    if len(seqs) != n:
        raise ExpertPlanError(f"{where}: returned {len(seqs)} sequences, {n} requested")
    for i, s in enumerate(seqs):
        s = np.asarray(s)
        if s.ndim != 2 or s.shape[1] != 2 or not (1 <= len(s) <= MAX_STEPS):
            raise ExpertPlanError(f"{where}: sequence {i} has shape {s.shape}, expected (T, 2) with 1 <= T <= {MAX_STEPS}")
        if not np.all(np.isfinite(s)):
            raise ExpertPlanError(f"{where}: sequence {i} contains NaN/inf")
        eps = 1e-9
        if s.min() < torque_min - eps or s.max() > torque_max + eps:
            raise ExpertPlanError(f"{where}: sequence {i} leaves the torque range [{torque_min}, {torque_max}] N m")
    dmin = min_pairwise_distance(seqs)
    thr = min_distance(torque_max, torque_min)
    if n > 1 and dmin < thr:
        raise ExpertPlanError(f"{where}: sequences not distinct (min pairwise distance {dmin:.4f} < {thr:.4f} N m)")
    return dmin


# ----- registry --------------------------------------------------------------------------------

#: task -> "module:Class". The experts engineer adds reaching/grasping modules with these names.
_REGISTRY: dict[str, str] = {
    Task.PACKING.value: "swim_demos.experts.packing:PackingExpert",
    Task.REACHING.value: "swim_demos.experts.reaching:ReachingExpert",
    Task.GRASPING.value: "swim_demos.experts.grasping:GraspingExpert",
}
_FACTORIES: dict[str, Callable[[], Expert]] = {}
#: Other experts a task can be generated with (``--expert TASK=NAME``); the registry's is "default".
_VARIANTS: dict[str, dict[str, str]] = {
    Task.GRASPING.value: {"feedback": "swim_demos.experts.wrap_feedback:FeedbackGraspingExpert",
                          "canonical": "swim_demos.experts.grasping:CanonicalGraspingExpert",
                          "robust": "swim_demos.experts.grasping:RobustGraspingExpert",
                          "pose_robust": "swim_demos.experts.grasping:PoseRobustGraspingExpert",
                          "refined": "swim_demos.experts.grasping:RefinedGraspingExpert",
                          "ratchet": "swim_demos.experts.grasping:RatchetGraspingExpert"},
}


def expert_variants(task: Task | str) -> tuple[str, ...]:
    """The expert names a task accepts: "default" (the registry's) and its variants."""
    return ("default", *_VARIANTS.get(Task(task).value, {}))


def register_expert(task: Task | str, factory: Callable[[], Expert]) -> None:
    """Override the expert of a task (tests, experiments)."""
    _FACTORIES[Task(task).value] = factory


def get_expert(task: Task | str, variant: str = "default") -> Expert:
    """A fresh expert for ``task`` (``variant``: one of ``expert_variants(task)``);
    ``ExpertUnavailable`` if none is implemented yet."""
    key = Task(task).value
    if variant != "default":
        if variant not in _VARIANTS.get(key, {}):
            raise ExpertUnavailable(f"no expert {variant!r} for task {key!r} (expected one of "
                                    f"{', '.join(expert_variants(key))})")
        ref = _VARIANTS[key][variant]
    elif key in _FACTORIES:
        return _FACTORIES[key]()
    else:
        ref = _REGISTRY[key]
    mod_name, cls_name = ref.split(":")
    try:
        module = importlib.import_module(mod_name)
    except ModuleNotFoundError as exc:
        if exc.name == mod_name:
            raise ExpertUnavailable(f"no expert for task {key!r} yet (expected {ref})") from None
        raise
    cls = getattr(module, cls_name, None)
    if cls is None:
        raise ExpertUnavailable(f"{mod_name} defines no {cls_name}")
    expert = cls()
    if not isinstance(expert, Expert):
        raise TypeError(f"{ref} does not implement the Expert protocol (task, last_search, plan)")
    return expert


def available_tasks() -> list[str]:
    out = []
    for t in Task:
        try:
            get_expert(t)
            out.append(t.value)
        except ExpertUnavailable:
            pass
    return out
