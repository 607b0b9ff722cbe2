"""Corrective demonstrations from a policy's own states (DAgger with a planning expert).

Why: a policy trained on the expert's demonstrations repeats the expert's commands closely *at the
expert's states* (``benchmarks/teacher_forced.py``) and still fails once its body has drifted from
them, because nothing in the dataset says what to do from there (covariate shift). Here the
policy is rolled out virtually on every training condition; where it fails, the rollout is cut at
chunk boundaries ``t`` (``branch_steps``) and the task's expert plans on from the state the
policy's first ``t`` commands lead to (``Expert.plan(..., prefix=)``). Each verified continuation
is recorded from step ``t`` on (the frame, tendons and anchors observed there and the expert's
commands) as one more episode of that condition. The episode index entry says where it came from
(``correction``: the policy, its seed, the branch step) and where it starts (``start_step``,
``start_command``: the episode clock and the last command sent, for checkpoints that read them).

Keeping the policy's own successes (``keep_successes``, self-imitation): a rollout that succeeds is
recorded whole, from reset, as one more episode of its condition (``correction.policy_success``),
verified on the rendered replay like every continuation. Why: which training condition the policy
grasps is largely a matter of the noise drawn (docs/policy.md), so its successful rollouts are
demonstrations from its own state distribution of what works; with no ``branch_steps`` a round
records only those (filtered behaviour cloning, no expert).

The output is a dataset of its own: the source's condition directories linked (not copied), plus
one ``<condition>.corrections-<policy>`` directory per source condition (committed atomically like the
generator's, so a killed run resumes where it stopped). Only training conditions are touched; the
test split is never rolled out here. The budget in conditions stays the source's; the number of
trajectories grows, and ``swim-flow demos report`` / the manifest say by how much.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from swim_demos import format as fmt
from swim_demos.writer import ConditionWriter, completed_conditions, rebuild_index, remove_partial
from swim_flow.folder_lock import lock_folder

#: A correction condition's id is ``<source id><SUFFIX><policy sha1[:8]>`` (dots and dashes
#: survive ``condition_dirname``; the policy part keeps a second round on a corrected source apart).
SUFFIX = ".corrections-"
TASKS = ("packing", "reaching", "grasping")


@dataclass
class CorrectConfig:
    """What to correct: ``source`` dataset, ``policy`` checkpoint, ``out`` dataset directory."""

    source: str
    policy: str
    out: str
    tasks: tuple[str, ...] = ("reaching", "grasping")
    branch_steps: tuple[int, ...] = (8, 16, 24, 32)
    policy_seeds: tuple[int, ...] = (0,)  # one policy rollout per seed and condition
    keep_successes: bool = False  # record the policy's successful rollouts too (module doc)
    seed: int = 0  # the expert's base seed
    conditions: int | None = None  # cap per task (tests, trials); None = all of the source's
    workers: int = 2
    progress: bool = True

    def validate(self) -> "CorrectConfig":
        for t in self.tasks:
            if t not in TASKS:
                raise ValueError(f"tasks: unknown task {t!r} (expected one of {', '.join(TASKS)})")
        if not self.tasks:
            raise ValueError("tasks: at least one task is required")
        if any(int(b) < 1 for b in self.branch_steps):
            raise ValueError(f"branch_steps: need steps >= 1, got {list(self.branch_steps)}")
        if not self.branch_steps and not self.keep_successes:
            raise ValueError("branch_steps: none given and keep_successes is off: nothing would be recorded")
        if not self.policy_seeds:
            raise ValueError("policy_seeds: at least one seed is required")
        if self.workers < 1:
            raise ValueError(f"workers: must be >= 1, got {self.workers}")
        if self.conditions is not None and self.conditions < 1:
            raise ValueError(f"conditions: must be >= 1, got {self.conditions}")
        if Path(self.out).resolve() == Path(self.source).resolve():
            raise ValueError("out: must differ from source (the source dataset is never modified)")
        return self

    def identity(self, source_fingerprint: str, policy_sha: str) -> dict[str, Any]:
        """What must match for a resume (the workers count and the progress bar do not)."""
        out = {"source_fingerprint": source_fingerprint, "policy_sha1": policy_sha,
               "tasks": sorted(self.tasks), "branch_steps": sorted(int(b) for b in self.branch_steps),
               "policy_seeds": [int(s) for s in self.policy_seeds], "seed": self.seed}
        if self.keep_successes:  # absent when off, so datasets made before the option still resume
            out["keep_successes"] = True
        return out


def policy_digest(ckpt_dir: str | Path) -> str:
    """SHA-1 over a checkpoint directory's files (names and bytes): which weights made the states."""
    d = Path(ckpt_dir)
    if not d.is_dir():
        raise ValueError(f"policy: {d} is not a checkpoint directory")
    h = hashlib.sha1()
    for p in sorted(q for q in d.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(d)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def correction_id(condition_id: str, policy_sha: str) -> str:
    """The id of the condition holding ``condition_id``'s corrections by the policy ``policy_sha``."""
    return condition_id + SUFFIX + policy_sha[:8]


def rollout_seed(base: int, condition_id: str, policy_seed: int) -> int:
    """The policy's noise seed for one condition and rollout (independent of scheduling)."""
    h = hashlib.sha256(f"correct:{base}:{policy_seed}:{condition_id}".encode()).digest()
    return int.from_bytes(h[:4], "little") >> 1


# ----- worker side ------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _worker_init(policy_dir: str) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    if _WORKER.get("policy_dir") != policy_dir:  # in-process runs (workers=1) may change policy
        _WORKER.pop("policy", None)
    _WORKER["policy_dir"] = policy_dir


def _worker_state() -> tuple[Any, Any]:
    if "policy" not in _WORKER:
        from swim_demos import sim
        from swim_vla.policy import Policy

        _WORKER["policy"] = Policy.load(_WORKER["policy_dir"])
        _WORKER["env"] = sim.make_env(render=True)
    return _WORKER["policy"], _WORKER["env"]


@dataclass
class Job:
    condition_id: str
    task: str
    spec: dict[str, Any]
    out: str
    branch_steps: tuple[int, ...]
    policy_seeds: tuple[int, ...]
    seed: int
    policy_sha: str  # the policy's digest
    keep_successes: bool = False
    expert: str = "default"  # the expert variant that made the source's demonstrations


def _record(writer: ConditionWriter, env: Any, spec: Any, seq: np.ndarray, t: int) -> tuple[Any, Any, np.ndarray]:
    """Replay ``seq`` from reset, rendering and recording only from step ``t`` (0: the whole
    sequence); (last observation, verdict, tendon lengths one step before the first recorded one)."""
    from swim_demos import sim

    renders = env.render_enabled
    try:
        env.render_enabled = t == 0  # the reset frame is observed only by a whole-episode record
        obs = sim.reset(env, spec)
        before = obs.tendons
        for k in range(t):
            env.render_enabled = k == t - 1  # the frame observed at step t
            before = obs.tendons
            obs = sim.step(env, seq[k])
        env.render_enabled = True
        writer.begin_episode()
        for k in range(t, len(seq)):
            writer.add_step(obs.image, obs.tendons, seq[k], obs.anchors, obs.backbone)
            obs = sim.step(env, seq[k])
        return obs, sim.evaluate(env, spec), np.asarray(before, float)
    finally:
        env.render_enabled = renders


def _record_episode(writer: ConditionWriter, env: Any, spec: Any, job: "Job", seq: np.ndarray, t: int,
                    policy_seed: int, rollout_seed_: int) -> None:
    """Record ``seq`` from step ``t`` as one episode; it must succeed on the rendered replay.
    ``t`` 0 is a policy's own successful rollout, whole; expert continuations start at a branch step >= 1."""
    from swim_demos.experts.base import ExpertPlanError

    policy_success = t == 0
    obs, result, before = _record(writer, env, spec, seq, t)
    if not result.success:
        what = "the policy's successful rollout" if policy_success else f"a continuation from step {t}"
        raise ExpertPlanError(f"{job.condition_id}: {what} succeeded in its rollout but failed on the "
                              f"rendered replay ({result.reason})")
    entry: dict[str, Any] = {"task": job.task, "instruction": spec.instruction, "spec": job.spec,
                             "source_condition": job.condition_id, "start_step": int(t)}
    if t > 0:
        entry.update({"start_command": np.asarray(seq[t - 1], float).tolist(),
                      "start_prev_tendons": before.tolist()})
    entry.update({
        "correction": {"policy_seed": policy_seed, "policy_rollout_seed": rollout_seed_, "branch_step": int(t),
                       "policy_success": policy_success},
        "success": True, "success_metrics": fmt.plain_json(result.metrics),
        "final_tendons": np.asarray(obs.tendons, float).tolist(),
        "final_anchors": np.asarray(obs.anchors, float).tolist(),
    })
    writer.end_episode(obs.image, obs.backbone, entry)


def correct_condition(job: Job) -> dict[str, Any]:
    """Roll the policy out on one condition, plan on from its failures, commit what verified."""
    from spirob.scene import SceneSpec
    from swim_demos.experts.base import ExpertPlanError, get_expert
    from swim_demos.generate import condition_seed
    from swim_deploy.virtual_rollout import virtual_rollout

    policy, env = _worker_state()
    spec = SceneSpec.from_dict(job.spec)
    expert = get_expert(job.task, job.expert)
    t0 = time.perf_counter()
    summary: dict[str, Any] = {"condition_id": job.condition_id, "task": job.task, "rollouts": [],
                               "planned": 0, "recorded": 0, "kept": 0, "expert_rollouts": 0}
    writer = ConditionWriter(job.out, correction_id(job.condition_id, job.policy_sha))
    sequences: list[list[list[float]]] = []  # each recorded episode's whole sequence from reset
    try:
        for ps in job.policy_seeds:
            seed = rollout_seed(job.seed, job.condition_id, ps)
            run = virtual_rollout(policy, spec, env=env, seed=seed)
            executed = np.asarray(run.commands, np.float64)
            summary["rollouts"].append({"policy_seed": ps, "seed": seed, "success": bool(run.success),
                                        "steps": len(executed)})
            if run.success:
                if job.keep_successes:  # its own states, and it got there: a demonstration as it is
                    _record_episode(writer, env, spec, job, executed.astype(np.float32), 0, ps, seed)
                    summary["recorded"] += 1
                    summary["kept"] += 1
                    sequences.append(executed.tolist())
                continue  # nothing to correct
            for t in job.branch_steps:
                if t >= len(executed):
                    break
                summary["planned"] += 1
                rng = np.random.default_rng(condition_seed(job.seed, f"{job.condition_id}@{ps}:{t}"))
                try:
                    seq = expert.plan(spec, rng, n=1, prefix=executed[:t])[0]
                except ExpertPlanError:
                    continue
                finally:
                    if expert.last_search is not None:
                        summary["expert_rollouts"] += expert.last_search.rollouts
                seq = np.asarray(seq, np.float32)
                _record_episode(writer, env, spec, job, seq, t, ps, seed)
                summary["recorded"] += 1
                sequences.append(np.asarray(seq, float).tolist())
        writer.commit({"task": job.task, "source_condition": job.condition_id, "spec": job.spec,
                       "rollouts": summary["rollouts"], "planned": summary["planned"],
                       "recorded": summary["recorded"], "kept": summary["kept"], "commands": sequences})
    except BaseException:
        writer.abort()
        raise
    summary["seconds"] = time.perf_counter() - t0
    return summary


# ----- parent side ------------------------------------------------------------------------------

def _source_conditions(source: Path, tasks: tuple[str, ...], cap: int | None) -> list[dict[str, Any]]:
    """The source's training conditions of ``tasks`` in index order (correction dirs skipped)."""
    seen: dict[str, dict[str, Any]] = {}
    for lineno, e in fmt.iter_jsonl(source / fmt.EPISODES):
        cid = e.get("condition_id")
        if e.get("task") not in tasks or cid in seen or "source_condition" in e:
            continue
        if "spec" not in e:
            raise fmt.DatasetFormatError(source / fmt.EPISODES, f"line {lineno}: episode carries no scene spec")
        seen[cid] = {"condition_id": cid, "task": e["task"], "spec": e["spec"]}
    out: list[dict[str, Any]] = []
    for task in tasks:
        rows = [c for c in seen.values() if c["task"] == task]
        out += rows[:cap] if cap is not None else rows
    return out


def _link_source(source: Path, out: Path) -> int:
    """Link every source condition directory into ``out`` (a resume keeps existing links)."""
    (out / fmt.CONDITIONS).mkdir(parents=True, exist_ok=True)
    n = 0
    for d in sorted((source / fmt.CONDITIONS).iterdir()):
        if d.name.startswith(".") or not d.is_dir():
            continue
        link = out / fmt.CONDITIONS / d.name
        if not link.exists():
            link.symlink_to(d.resolve(), target_is_directory=True)
        n += 1
    return n


def _open_manifest(cfg: CorrectConfig, identity: dict[str, Any]) -> dict[str, Any]:
    out = Path(cfg.out)
    path = out / fmt.MANIFEST
    if path.exists():
        manifest = fmt.check_manifest(out)
        old = manifest.get("generation", {}).get("identity")
        if old != identity:
            raise fmt.DatasetFormatError(path, f"was made with {old}, this run asks for {identity}; "
                                         "use a new --out or the same settings")
        return manifest
    from swim_demos.writer import create_manifest

    return create_manifest(out, identity)


def correct(cfg: CorrectConfig) -> dict[str, Any]:
    """Make (or resume) the corrected dataset; returns the run summary (also in the manifest)."""
    from swim_demos.stats import stats_from_disk, write_stats

    cfg.validate()
    source, out = Path(cfg.source), Path(cfg.out)
    src_manifest = fmt.check_manifest(source)
    if src_manifest.get("status") != "complete":
        raise fmt.DatasetFormatError(source / fmt.MANIFEST, f"status is {src_manifest.get('status')!r}, "
                                     "not 'complete': finish `swim-flow demos generate` first")
    identity = cfg.identity(str(src_manifest.get("fingerprint")), policy_digest(cfg.policy))
    # continuations come from the expert that made the source's demonstrations
    experts = fmt.dataset_experts(src_manifest)
    if experts:
        identity["experts"] = experts
    with lock_folder(out, "correction run"):
        manifest = _open_manifest(cfg, identity)
        removed = remove_partial(out)
        if removed:
            print(f"removed {len(removed)} partial correction(s) of a killed run", file=sys.stderr)
        _link_source(source, out)
        done = completed_conditions(out)
        conditions = _source_conditions(source, tuple(cfg.tasks), cfg.conditions)
        jobs = [Job(c["condition_id"], c["task"], c["spec"], str(out), tuple(int(b) for b in sorted(cfg.branch_steps)),
                    tuple(int(s) for s in cfg.policy_seeds), cfg.seed, identity["policy_sha1"], cfg.keep_successes,
                    experts.get(c["task"], "default"))
                for c in conditions if correction_id(c["condition_id"], identity["policy_sha1"]) not in done]
        t0 = time.perf_counter()
        summaries = _run(jobs, cfg)
        wall = time.perf_counter() - t0
        entries = rebuild_index(out, [cid for c in conditions  # each source condition, then its corrections
                                      for cid in (c["condition_id"], correction_id(c["condition_id"], identity["policy_sha1"]))])
        write_stats(out, stats_from_disk(out))
        run = summarize(completed_conditions(out), summaries, wall, identity["policy_sha1"])
        index_bytes = (out / fmt.EPISODES).read_bytes()
        manifest.update({"status": "complete", "n_episodes": len(entries),
                         "source": {"path": str(source), "fingerprint": src_manifest.get("fingerprint")},
                         "policy": {"path": str(cfg.policy), "sha1": identity["policy_sha1"]},
                         "fingerprint": fmt.fingerprint_of(index_bytes),
                         "runs": manifest.get("runs", []) + [run]})
        fmt.write_json_atomic(out / fmt.MANIFEST, manifest)
    return run


def _run(jobs: list[Job], cfg: CorrectConfig) -> list[dict[str, Any]]:
    from tqdm import tqdm

    summaries: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="corrections", unit="cond", disable=not cfg.progress, dynamic_ncols=True)

    def finished(summary: dict[str, Any]) -> None:
        summaries.append(summary)
        bar.set_postfix(recorded=sum(s["recorded"] for s in summaries))
        bar.update()

    try:
        if cfg.workers == 1:
            _worker_init(cfg.policy)
            for job in jobs:
                finished(correct_condition(job))
            return summaries
        with ProcessPoolExecutor(cfg.workers, mp_context=get_context("spawn"), initializer=_worker_init,
                                 initargs=(cfg.policy,)) as pool:
            pending = {pool.submit(correct_condition, j) for j in jobs}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    finished(f.result())  # a worker's error stops the run (committed work stays)
        return summaries
    finally:
        bar.close()


def correction_policy(condition_id: str) -> str | None:
    """The policy (SHA-1 prefix) of a correction condition's id; None for a source condition."""
    return condition_id.rsplit(SUFFIX, 1)[1] if SUFFIX in condition_id else None


def correction_policies(done: dict[str, dict[str, Any]]) -> list[str]:
    """The policies (SHA-1 prefixes) whose corrections are on disk: one per round of corrections."""
    return sorted({correction_policy(cid) for cid, meta in done.items()
                   if correction_policy(cid) and "rollouts" in meta})


def summarize(done: dict[str, dict[str, Any]], summaries: list[dict[str, Any]], wall: float,
              policy_sha: str | None = None) -> dict[str, Any]:
    """Per task over the correction conditions on disk (only ``policy_sha``'s when given: a dataset
    corrected again holds the earlier rounds too): policy rollouts and successes, branches planned,
    episodes recorded and steps added; plus this run's wall time and expert rollouts."""
    per_task: dict[str, dict[str, Any]] = {}
    for cid, meta in done.items():
        if "source_condition" not in meta or "rollouts" not in meta:
            continue  # a linked source condition
        if policy_sha is not None and correction_policy(cid) != policy_sha[:8]:
            continue  # an earlier round's, linked from the source
        row = per_task.setdefault(meta["task"], {"conditions": 0, "policy_rollouts": 0, "policy_successes": 0,
                                                 "planned": 0, "recorded": 0, "kept": 0, "steps": 0})
        row["conditions"] += 1
        row["policy_rollouts"] += len(meta["rollouts"])
        row["policy_successes"] += sum(bool(r["success"]) for r in meta["rollouts"])
        row["planned"] += int(meta["planned"])
        row["recorded"] += int(meta["recorded"])
        row["kept"] += int(meta.get("kept", 0))  # rounds made before keep_successes have none
        row["steps"] += sum(int(e["length"]) for e in meta["episodes"])
    out = {"per_task": per_task, "wall_seconds": wall, "conditions_this_run": len(summaries),
           "expert_rollouts_this_run": sum(s["expert_rollouts"] for s in summaries)}
    if policy_sha is not None:
        out["policy_sha1"] = policy_sha
    return out


def format_summary(run: dict[str, Any]) -> str:
    lines = [f"corrections from policy {run['policy_sha1'][:8]}:"] if run.get("policy_sha1") else []
    lines.append(f"{'task':10s} {'conds':>5s} {'policy ok':>10s} {'branches':>8s} {'recorded':>8s} "
                 f"{'own':>5s} {'steps':>6s}")
    for task, r in sorted(run["per_task"].items()):
        lines.append(f"{task:10s} {r['conditions']:5d} {r['policy_successes']:4d}/{r['policy_rollouts']:<5d} "
                     f"{r['planned']:8d} {r['recorded']:8d} {r['kept']:5d} {r['steps']:6d}")
    lines.append(f"this run: {run['conditions_this_run']} conditions, {run['expert_rollouts_this_run']} expert "
                 f"rollouts, {run['wall_seconds'] / 60:.1f} min")
    return "\n".join(lines)
