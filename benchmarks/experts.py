"""Expert benchmark (run by hand): acceptance rate, search seconds per condition, projected wall
time of the full default dataset, and the experts' success rate on the *test* conditions.

    .venv/bin/python benchmarks/experts.py [--task grasping] [--conditions N] [--test N]
        [--render-seconds-per-traj S] [--workers 2]

Train: every (or the first N) training slot's own condition is planned with n=4 exactly as the
generator does (seed from the condition id); the generator's redraws of failed slots are not
tried here, so "planned" is the first-draw rate (docs/dataset.md, "Slots and redraws"). Test: one sequence per test condition (n=1), the upper bound
for a policy. The projection adds the measured per-trajectory replay+render+write cost
(``--render-seconds-per-traj``, from benchmarks/demos.py) and divides by the worker count.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def run(task: str, split: str, n_cond: int | None, n_per: int) -> dict:
    from spirob.sampling import sample_conditions
    from swim_demos.experts.base import ExpertPlanError, get_expert
    from swim_demos.generate import condition_seed

    specs = sample_conditions(task, split, n=n_cond)
    expert = get_expert(task)
    ok = rollouts = accepted = 0
    secs: list[float] = []
    failed: list[str] = []
    for spec in specs:
        t0 = time.perf_counter()
        try:
            expert.plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=n_per)
            ok += 1
        except ExpertPlanError:
            failed.append(spec.condition_id)
        secs.append(time.perf_counter() - t0)
        st = expert.last_search
        rollouts += st.rollouts
        accepted += st.accepted
    return {"task": task, "split": split, "conditions": len(specs), "ok": ok, "failed": failed,
            "rollouts": rollouts, "accepted": accepted, "seconds": secs}


def _per_shape(task: str, split: str, r: dict) -> str:
    """Planned / total and mean search seconds per target shape (reaching/grasping only)."""
    from spirob.sampling import sample_conditions

    specs = sample_conditions(task, split, n=r["conditions"])
    if not specs or specs[0].target is None:
        return ""
    failed = set(r["failed"])
    rows: dict[str, list] = {}
    for spec, sec in zip(specs, r["seconds"]):
        row = rows.setdefault(spec.target.shape.value, [0, 0, 0.0])
        row[0] += spec.condition_id not in failed
        row[1] += 1
        row[2] += sec
    return "          per shape: " + ", ".join(
        f"{k} {a}/{n} ({t / n:.1f} s)" for k, (a, n, t) in sorted(rows.items()))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", action="append", default=None)
    ap.add_argument("--conditions", type=int, default=None, help="train conditions per task (default all)")
    ap.add_argument("--test", type=int, default=None, help="test conditions per task (default all, 0 = skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-train", action="store_true",
                    help="only the test-split success rate (run it beside a train-only run on a 2nd core)")
    ap.add_argument("--render-seconds-per-traj", type=float, default=0.25)
    args = ap.parse_args()
    import torch  # noqa: F401  (only to cap threads if present)
    torch.set_num_threads(1)

    from spirob.sampling import default_count

    tasks = args.task or ["packing", "reaching", "grasping"]
    total_projection = 0.0
    for task in tasks:
        if args.skip_train:
            t = run(task, "test", args.test, 1)
            print(f"{task:9s} test : expert success {t['ok']}/{t['conditions']} = "
                  f"{t['ok'] / max(1, t['conditions']):.2f} ({np.mean(t['seconds']):.2f} s/condition)")
            print(_per_shape(task, "test", t))
            continue
        r = run(task, "train", args.conditions, 4)
        s = np.array(r["seconds"])
        full = default_count(task, "train")
        proj = (s.mean() + 4 * args.render_seconds_per_traj) * full / args.workers
        total_projection += proj
        rate = r["accepted"] / max(1, r["rollouts"])
        print(f"{task:9s} train: {r['ok']}/{r['conditions']} conditions planned, acceptance "
              f"{r['accepted']}/{r['rollouts']} = {rate:.2f}, search {s.mean():.2f} s/condition "
              f"(median {np.median(s):.2f}, max {s.max():.2f}); projected full ({full} cond, "
              f"{args.workers} workers, incl. render): {proj / 60:.1f} min")
        if r["failed"]:
            print(f"          failed: {', '.join(r['failed'])}")
        print(_per_shape(task, "train", r))
        if args.test != 0:
            t = run(task, "test", args.test, 1)
            print(f"{task:9s} test : expert success {t['ok']}/{t['conditions']} = "
                  f"{t['ok'] / max(1, t['conditions']):.2f} "
                  f"({np.mean(t['seconds']):.2f} s/condition)")
            print(_per_shape(task, "test", t))
    print(f"projected full default dataset: {total_projection / 60:.1f} min")


if __name__ == "__main__":
    main()
