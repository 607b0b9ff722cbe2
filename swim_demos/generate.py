"""Parallel, resumable, deterministic generation of the demonstration dataset.

For every training condition of each task: ask the task's expert for ``n_per_condition`` distinct
successful command sequences, replay each *with rendering*, record per 10 Hz step the frame
observed before the command, the tendon lengths, the command, the 4 anchors and the backbone,
re-check success on the replayed final state, and commit the condition atomically
(``swim_demos.writer``). Workers are separate processes (spawned, each with its own MuJoCo/EGL
context); the parent only schedules, shows a progress bar and rebuilds index + stats at the end.

Redraws: when the expert cannot solve a slot's condition, the slot is filled with the sampler's
next redraw of it (``spirob.sampling.get_condition(..., draw=k)``: same split, same shape or
direction), up to ``max_draws`` draws. The dataset keeps the paper's counts and its per-shape
balance; every draw tried is recorded in the slot's ``condition.json`` (``draws``) and counted in
the run summary, so how often the expert failed stays visible. The test split is never redrawn
(the expert's test success, measured by ``swim-flow demos report``, is on the sampler's own list).

Determinism: the expert's rng for a condition is seeded from (base seed, condition id) only, so
the result does not depend on worker count or scheduling order; the index is written in the
sampler's slot order. Resume: slots already filled on disk are skipped; temp dirs of
killed workers are deleted; a manifest with a different config is refused.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from swim_demos import format as fmt
from swim_demos.provenance import differences, software_versions
from swim_demos.writer import (
    ConditionWriter, completed_conditions, create_manifest, rebuild_index, remove_partial,
)
from swim_flow.folder_lock import lock_folder

TASKS = ("packing", "reaching", "grasping")
#: The tasks whose layouts have distractors, so a confuser share can apply to them.
CONFUSER_TASKS = ("reaching", "grasping")


@dataclass
class GenerateConfig:
    """What to generate. ``conditions`` caps the conditions per task (None = the paper's counts)."""

    out: str
    tasks: tuple[str, ...] = TASKS
    conditions: int | None = None
    workers: int = 2
    seed: int = 0
    n_per_condition: int = 4
    split: str = "train"
    sampler_seed: int = 0  # the condition split's seed (spirob.sampling); keep 0 = paper splits
    #: Conditions tried per slot (the slot's own + redraws) before it is recorded as failed.
    max_draws: int = 24
    #: Share of reaching/grasping training layouts given a distractor of the target's colour and
    #: another shape (``spirob.sampling.get_condition``); 0 = the paper's sampler. A number applies
    #: to both tasks, a mapping ``{task: share}`` to each task on its own (absent tasks: 0).
    confusers: float | dict[str, float] = 0.0
    #: task -> expert variant (``experts.base.expert_variants``); absent = the task's default.
    experts: dict[str, str] = field(default_factory=dict)
    progress: bool = True

    def validate(self) -> "GenerateConfig":
        for t in self.tasks:
            if t not in TASKS:
                raise ValueError(f"tasks: unknown task {t!r} (expected one of {', '.join(TASKS)})")
        if not self.tasks:
            raise ValueError("tasks: at least one task is required")
        if self.conditions is not None and self.conditions < 1:
            raise ValueError(f"conditions: must be >= 1, got {self.conditions}")
        if self.workers < 1:
            raise ValueError(f"workers: must be >= 1, got {self.workers}")
        if self.max_draws < 1:
            raise ValueError(f"max_draws: must be >= 1, got {self.max_draws}")
        if self.n_per_condition < 1:
            raise ValueError(f"n_per_condition: must be >= 1, got {self.n_per_condition}")
        if self.split not in ("train", "test"):
            raise ValueError(f"split: must be 'train' or 'test', got {self.split!r}")
        from spirob.sampling import check_confusers  # the sampler's own check, one place

        if isinstance(self.confusers, dict):
            for task, share in self.confusers.items():
                if task not in CONFUSER_TASKS:
                    raise ValueError(f"confusers: only {' and '.join(CONFUSER_TASKS)} layouts have distractors, "
                                     f"got task {task!r}")
                try:
                    check_confusers(share, self.split)
                except ValueError as exc:
                    raise ValueError(str(exc).replace("confusers:", f"confusers.{task}:", 1)) from None
        else:
            check_confusers(self.confusers, self.split)
        from swim_demos.experts.base import expert_variants

        for task, name in self.experts.items():
            if task not in TASKS:
                raise ValueError(f"experts: unknown task {task!r} (expected one of {', '.join(TASKS)})")
            if name not in expert_variants(task):
                raise ValueError(f"experts.{task}: unknown expert {name!r} (expected one of "
                                 f"{', '.join(expert_variants(task))})")
        return self

    def expert_of(self, task: str) -> str:
        return self.experts.get(task, "default")

    def confusers_of(self, task: str) -> float:
        """The confuser share of one task's layouts."""
        if isinstance(self.confusers, dict):
            return float(self.confusers.get(task, 0.0))
        return float(self.confusers) if task in CONFUSER_TASKS else 0.0

    def identity(self) -> dict[str, Any]:
        """The settings that must match for a resume to be valid. ``max_draws`` is not one of
        them: draws are deterministic, so a slot filled at draw k is the same under any larger
        cap, and a resume with a larger cap retries just the slots that failed."""
        ident = {"seed": self.seed, "n_per_condition": self.n_per_condition, "split": self.split,
                 "sampler_seed": self.sampler_seed}
        shares = {t: self.confusers_of(t) for t in CONFUSER_TASKS}
        if len(set(shares.values())) == 1:  # one share for both: a number, as before per-task shares
            if shares["grasping"]:  # absent at 0, so datasets made before the option still resume
                ident["confusers"] = shares["grasping"]
        else:
            ident["confusers"] = {t: p for t, p in shares.items() if p}
        chosen = {t: n for t, n in sorted(self.experts.items()) if n != "default"}
        if chosen:  # likewise absent with the default experts
            ident["experts"] = chosen
        return ident


def condition_seed(base_seed: int, condition_id: str) -> int:
    """A stable 63-bit seed from the base seed and the condition id (independent of scheduling)."""
    h = hashlib.sha256(f"{base_seed}:{condition_id}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


@dataclass
class Job:
    """One slot: its first-draw condition (``spec``) and how to redraw it."""

    task: str
    order: int
    spec: dict[str, Any]
    seed: int  # the generation's base seed (each draw's rng: condition_seed(seed, its id))
    n: int
    out: str
    index: int = 0
    split: str = "train"
    sampler_seed: int = 0
    max_draws: int = 1
    confusers: float = 0.0
    expert: str = "default"  # the task's expert variant

    @property
    def slot(self) -> str:
        return self.spec["condition_id"]

    def draw(self, k: int) -> Any:
        """The slot's k-th condition (0 = its own)."""
        from spirob.sampling import get_condition
        from spirob.scene import SceneSpec

        if k == 0:
            return SceneSpec.from_dict(self.spec)
        return get_condition(self.task, self.split, self.index, self.sampler_seed, draw=k,
                             confusers=self.confusers)


# ----- worker side ------------------------------------------------------------------------------

_WORKER_ENV: dict[str, Any] = {}


def _render_env():
    """One rendering env per worker process, built lazily (experts use ``sim.physics_env``)."""
    if not _WORKER_ENV:
        from swim_demos import sim

        _WORKER_ENV["render"] = sim.make_env(render=True)
    return _WORKER_ENV["render"]


@dataclass
class SlotPlan:
    """What planning a slot gave: the condition used, its sequences (none if every draw failed)
    and the draws tried on the way."""

    spec: Any
    seed: int  # the expert seed of ``spec``
    sequences: list
    min_distance: float
    error: str | None
    search: dict[str, Any]  # the last draw's stats with rollouts/accepted/seconds summed over all
    draws: list[dict[str, Any]]


def _plan_slot(job: Job, tmin: float, tmax: float) -> SlotPlan:
    """Plan the slot's draws in turn until one yields ``job.n`` distinct verified sequences; a
    slot that fails every draw is reported with its own (first) condition."""
    from swim_demos.experts.base import ExpertPlanError, check_plan, get_expert

    expert = get_expert(job.task, job.expert)
    draws: list[dict[str, Any]] = []
    total: dict[str, Any] = {}
    for k in range(job.max_draws):
        spec = job.draw(k)
        seed = condition_seed(job.seed, spec.condition_id)
        try:
            seqs = expert.plan(spec, np.random.default_rng(seed), n=job.n)
            dmin = check_plan(seqs, job.n, tmin, tmax, where=f"{job.task} expert on {spec.condition_id}")
            error = None
        except ExpertPlanError as exc:
            seqs, dmin, error = [], float("nan"), str(exc)
        search = expert.last_search.to_dict() if expert.last_search is not None else {}
        for key in ("rollouts", "accepted", "seconds"):
            total[key] = total.get(key, 0) + search.get(key, 0)
        total["acceptance_rate"] = total["accepted"] / total["rollouts"] if total["rollouts"] else 0.0
        draws.append({"condition_id": spec.condition_id, "seed": seed, "error": error,
                      "rollouts": search.get("rollouts", 0)})
        if error is None:
            return SlotPlan(spec, seed, seqs, dmin, None, {**search, **total}, draws)
    return SlotPlan(job.draw(0), draws[0]["seed"], [], float("nan"), error, {**search, **total}, draws)


def run_condition(job: Job) -> dict[str, Any]:
    """Plan (redrawing if need be), replay with rendering, verify and commit one slot."""
    from swim_demos import sim
    from swim_demos.experts.base import ExpertPlanError

    render_env = _render_env()
    tmin, tmax = sim.torque_range(render_env)
    t0 = time.perf_counter()
    plan = _plan_slot(job, tmin, tmax)
    spec, seed, seqs, dmin, error, search = (plan.spec, plan.seed, plan.sequences, plan.min_distance,
                                             plan.error, plan.search)
    spec_dict = spec.to_dict()
    summary: dict[str, Any] = {"condition_id": spec.condition_id, "slot": job.slot, "task": job.task,
                               "status": "ok", "draws": len(plan.draws)}
    summary["search_seconds"] = time.perf_counter() - t0
    summary["search"] = search

    writer = ConditionWriter(job.out, spec.condition_id)
    try:
        t1 = time.perf_counter()
        render_s = 0.0
        for k, cmds in enumerate(seqs):
            cmds = np.asarray(cmds, np.float32)
            writer.begin_episode()
            obs = sim.reset(render_env, spec)
            for t in range(len(cmds)):
                writer.add_step(obs.image, obs.tendons, cmds[t], obs.anchors, obs.backbone)
                tr = time.perf_counter()
                obs = sim.step(render_env, cmds[t])
                render_s += time.perf_counter() - tr
            result = sim.evaluate(render_env, spec)
            if not result.success:
                raise ExpertPlanError(
                    f"{spec.condition_id}: sequence {k} succeeded in the expert's rollout but failed "
                    f"on the rendered replay ({result.reason}); the expert is not deterministic or "
                    f"uses a different env configuration")
            writer.end_episode(obs.image, obs.backbone, {
                "task": job.task, "instruction": spec.instruction, "seed": seed, "spec": spec_dict,
                "slot": job.slot, "draw": len(plan.draws) - 1,
                "success": bool(result.success), "success_metrics": fmt.plain_json(result.metrics),
                "final_tendons": np.asarray(obs.tendons, float).tolist(),
                "final_anchors": np.asarray(obs.anchors, float).tolist(),
                # no timings here: the index is fingerprinted and must be reproducible
                "expert": {"min_pairwise_distance": dmin,
                           "search": {k: v for k, v in search.items() if k != "seconds"}},
            })
        summary["replay_seconds"] = time.perf_counter() - t1
        summary["sim_render_seconds"] = render_s
        summary["write_seconds"] = writer.write_seconds
        summary["frames"] = writer.frames_written
        if error is not None:
            summary["status"], summary["error"] = "failed", error
        writer.commit({
            "task": job.task, "order": job.order, "seed": seed, "spec": spec_dict,
            "slot": job.slot, "draws": plan.draws,
            "status": summary["status"], "error": error, "n_requested": job.n,
            "min_pairwise_distance": dmin, "search": search,
            "commands": [np.asarray(s, float).tolist() for s in seqs],
        })
    except BaseException:
        writer.abort()
        raise
    return summary


def _worker_init() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("OMP_NUM_THREADS", "1")


# ----- parent side ------------------------------------------------------------------------------

def plan_jobs(cfg: GenerateConfig) -> list[Job]:
    from spirob.sampling import sample_conditions

    jobs: list[Job] = []
    for task in cfg.tasks:
        specs = sample_conditions(task, cfg.split, n=cfg.conditions, seed=cfg.sampler_seed,
                                  confusers=cfg.confusers_of(task))
        n_draws = cfg.max_draws if cfg.split == "train" else 1
        for i, spec in enumerate(specs):
            jobs.append(Job(task, len(jobs), spec.to_dict(), cfg.seed, cfg.n_per_condition, cfg.out,
                            index=i, split=cfg.split, sampler_seed=cfg.sampler_seed, max_draws=n_draws,
                            confusers=cfg.confusers_of(task), expert=cfg.expert_of(task)))
    return jobs


def _open_manifest(cfg: GenerateConfig) -> dict[str, Any]:
    root = Path(cfg.out)
    path = root / fmt.MANIFEST
    if path.exists():
        manifest = fmt.check_manifest(root)
        old = manifest.get("generation", {}).get("identity")
        if old != cfg.identity():
            raise fmt.DatasetFormatError(path, f"was generated with {old}, this run asks for "
                                         f"{cfg.identity()}; use a new --out or the same settings")
        earlier = [r["software"] for r in manifest.get("runs", []) if "software" in r]
        changed = differences(earlier[-1], software_versions()) if earlier else []
        if changed:
            print(f"warning: {path}: resuming a dataset generated with other software ({', '.join(changed)}); "
                  "its new frames may not match the earlier ones byte for byte", file=sys.stderr)
        return manifest
    return create_manifest(root, cfg.identity())


def generate(cfg: GenerateConfig) -> dict[str, Any]:
    """Run (or resume) a generation; returns the summary that is also stored in the manifest."""
    from swim_demos.experts.base import get_expert

    cfg.validate()
    for task in cfg.tasks:  # fail before any work if a task has no expert (ExpertUnavailable)
        get_expert(task, cfg.expert_of(task))
    root = Path(cfg.out)
    lock = lock_folder(root, "generation")
    try:
        return _generate_locked(cfg, root)
    finally:
        lock.close()


def _generate_locked(cfg: GenerateConfig, root: Path) -> dict[str, Any]:
    manifest = _open_manifest(cfg)
    removed = remove_partial(root)
    jobs = plan_jobs(cfg)
    metas = completed_conditions(root)
    done = filled_slots(metas)
    retry = [j for j in jobs if j.slot in done and _retry_failed(metas[done[j.slot]], j)]
    for j in retry:  # failed with fewer draws than now allowed: redo the slot from draw 0
        shutil.rmtree(root / fmt.CONDITIONS / fmt.condition_dirname(done.pop(j.slot)))
    if retry:
        print(f"resume: retrying {len(retry)} failed slot(s) with up to {cfg.max_draws} draws", file=sys.stderr)
    todo = [j for j in jobs if j.slot not in done]
    t_start = time.perf_counter()
    summaries: list[dict[str, Any]] = []
    if removed:
        print(f"resume: removed {len(removed)} partial condition(s)", file=sys.stderr)
    if done:
        print(f"resume: {len(done)} condition(s) already complete, {len(todo)} to go", file=sys.stderr)
    if todo:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="cond",
                   desc="demos", disable=not cfg.progress, dynamic_ncols=True)
        ctx = get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(cfg.workers, len(todo)), mp_context=ctx,
                                 initializer=_worker_init) as pool:
            pending = {pool.submit(run_condition, j) for j in todo}
            try:
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        s = fut.result()  # a bug in a worker aborts the run; completed work stays
                        summaries.append(s)
                        bar.update(1)
                        bar.set_postfix_str(f"{s['task']} {s['status']}")
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
        bar.close()
    wall = time.perf_counter() - t_start
    return finalize(root, jobs, manifest, summaries, wall)


def finalize(root: Path, jobs: list[Job], manifest: dict[str, Any],
             summaries: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    """Rebuild index and stats from what is on disk and record a run summary in the manifest."""
    from swim_demos.stats import stats_from_disk, write_stats

    done = completed_conditions(root)
    slots = filled_slots(done)
    order = [slots.get(j.slot, j.slot) for j in jobs]
    entries = rebuild_index(root, order)
    missing = [j.slot for j in jobs if j.slot not in slots]
    if entries:
        write_stats(root, stats_from_disk(root))
    run = summarize(done, summaries, wall)
    run["software"] = software_versions()
    runs = manifest.get("runs", []) + [run]
    index_bytes = (root / fmt.EPISODES).read_bytes()
    manifest.update({
        "status": "complete" if not missing else "incomplete",
        "n_episodes": len(entries),
        "n_conditions": len(done),
        "missing_conditions": missing,
        "fingerprint": fmt.fingerprint_of(index_bytes),
        "runs": runs,
    })
    fmt.write_json_atomic(root / fmt.MANIFEST, manifest)
    return run


def _n_draws(meta: dict[str, Any]) -> int:
    return len(meta.get("draws", [None]))  # conditions written before redraws: one draw


def _retry_failed(meta: dict[str, Any], job: Job) -> bool:
    return meta["status"] != "ok" and _n_draws(meta) < job.max_draws


def filled_slots(done: dict[str, dict[str, Any]]) -> dict[str, str]:
    """slot id -> id of the condition that filled it, from ``completed_conditions(root)``."""
    return {meta.get("slot", cid): cid for cid, meta in done.items()}


def tally(done: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per task, from ``completed_conditions(root)``: conditions, failed, redrawn slots, draws
    tried, episodes, rollouts, accepted and the acceptance rate (generation summary and report)."""
    per_task: dict[str, dict[str, Any]] = {}
    for meta in done.values():
        t = per_task.setdefault(meta["task"], {"conditions": 0, "failed": 0, "episodes": 0,
                                               "rollouts": 0, "accepted": 0, "redrawn": 0, "draws": 0})
        ok = meta["status"] == "ok"
        t["conditions"] += 1
        t["failed"] += not ok
        t["draws"] += _n_draws(meta)
        t["redrawn"] += ok and _n_draws(meta) > 1
        t["episodes"] += len(meta["episodes"])
        t["rollouts"] += meta["search"].get("rollouts", 0)
        t["accepted"] += meta["search"].get("accepted", 0)
    for t in per_task.values():
        t["acceptance_rate"] = t["accepted"] / t["rollouts"] if t["rollouts"] else None
    return per_task


def summarize(done: dict[str, dict[str, Any]], summaries: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    """Acceptance rates (from all complete conditions) and this run's timing split."""
    per_task = tally(done)
    frames = sum(s.get("frames", 0) for s in summaries)
    tot = lambda k: sum(s.get(k, 0.0) for s in summaries)  # noqa: E731
    return {
        "wall_seconds": wall, "conditions_this_run": len(summaries), "per_task": per_task,
        "search_seconds": tot("search_seconds"), "replay_seconds": tot("replay_seconds"),
        "sim_render_seconds": tot("sim_render_seconds"), "write_seconds": tot("write_seconds"),
        "frames": frames,
        "write_ms_per_frame": 1e3 * tot("write_seconds") / frames if frames else None,
        "render_ms_per_frame": 1e3 * tot("sim_render_seconds") / frames if frames else None,
    }


def format_summary(run: dict[str, Any], root: Path | None = None) -> str:
    lines = [f"{'task':<10}{'conds':>6}{'failed':>7}{'redrawn':>8}{'draws':>6}{'episodes':>9}"
             f"{'rollouts':>9}{'accept':>8}"]
    for task, t in sorted(run["per_task"].items()):
        acc = "-" if t["acceptance_rate"] is None else f"{100 * t['acceptance_rate']:.0f}%"
        lines.append(f"{task:<10}{t['conditions']:>6}{t['failed']:>7}{t.get('redrawn', 0):>8}"
                     f"{t.get('draws', t['conditions']):>6}{t['episodes']:>9}{t['rollouts']:>9}{acc:>8}")
    lines.append(
        f"this run: {run['conditions_this_run']} conditions in {run['wall_seconds']:.1f} s wall; "
        f"worker time: search {run['search_seconds']:.1f} s, replay {run['replay_seconds']:.1f} s "
        f"(sim+render {run['sim_render_seconds']:.1f} s, write {run['write_seconds']:.1f} s)")
    if run["frames"]:
        lines.append(f"{run['frames']} frames: sim+render {run['render_ms_per_frame']:.2f} ms/frame, "
                     f"write {run['write_ms_per_frame']:.2f} ms/frame")
    if root is not None:
        size = sum(p.stat().st_size for p in Path(root).rglob("*") if p.is_file())
        lines.append(f"dataset size on disk: {size / 2**20:.1f} MiB")
    return "\n".join(lines)
