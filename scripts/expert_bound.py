"""An expert's test bound (run by hand): one planned sequence per held-out test condition, rolled
out and checked again, per target shape — the upper bound a policy trained on that expert's
demonstrations is measured against (docs/tasks.md). With ``--eval`` a policy's results on the same
draw are split by whether the expert grasps each condition (docs/policy.md, "The expert's reach
bounds the policy's grasps").

    MUJOCO_GL=egl .venv/bin/python scripts/expert_bound.py --expert refined [--task grasping]
        [--conditions N] [--workers 2] [--draw K] [--json OUT] [--eval runs/eval/grasping_0/results.jsonl]
    .venv/bin/python scripts/expert_bound.py --bound OUT --eval runs/other_eval/grasping_0/results.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    from swim_demos.experts.base import expert_variants
    from swim_demos.report import expert_test_success

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default=None, choices=["packing", "reaching", "grasping"],
                    help="the task (default grasping, or the --bound file's)")
    ap.add_argument("--expert", default=None,
                    help="expert name (see `swim-flow demos generate --expert`; default: the default expert)")
    ap.add_argument("--conditions", type=int, default=None, help="first N test conditions (default: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--draw", type=int, default=None,
                    help="the test conditions' draw: the --seed of the `swim-flow eval` to compare with (default 0)")
    ap.add_argument("--json", type=Path, default=None, help="write the whole result here")
    ap.add_argument("--bound", type=Path, default=None,
                    help="a bound written by --json before: use it instead of planning every condition again "
                         "(its task, expert, draw and count must agree with any of those given)")
    ap.add_argument("--eval", type=Path, default=None,
                    help="a `swim-flow eval` results.jsonl of the same draw: its successes split by the expert's")
    args = ap.parse_args(argv)
    if args.eval is not None and not args.eval.is_file():
        ap.error(f"--eval {args.eval}: no such file")
    if args.workers < 1 or (args.conditions is not None and args.conditions < 1):
        ap.error("--workers and --conditions must be >= 1")
    saved = _saved_bound(ap, args) if args.bound is not None else None
    task = saved["task"] if saved else args.task or "grasping"
    rows = _eval_rows(ap, args.eval, task) if args.eval is not None else None
    if saved:
        r = saved
        print(f"{r['task']}, {r['expert']} expert: {r['successes']}/{r['n']} test conditions of draw {r['draw']} "
              f"(saved in {args.bound})")
    else:
        expert = args.expert or "default"
        if expert not in expert_variants(task):
            ap.error(f"--expert: {task} has no expert {expert!r} (known: {', '.join(expert_variants(task))})")
        r = expert_test_success(task, args.conditions, workers=args.workers, expert=expert, draw=args.draw or 0)
        print(f"{r['task']}, {r['expert']} expert: {r['successes']}/{r['n']} test conditions of draw {r['draw']} "
              f"in {r['seconds'] / 60:.1f} min ({args.workers} workers)")
    if r["per_target_shape"]:
        print("| target | grasped |\n|---|---|")
        for shape, (ok, n) in sorted(r["per_target_shape"].items()):
            print(f"| {shape.replace('_', ' ')} | {ok}/{n} |")
    print("missed:", " ".join(c.rsplit("-", 1)[-1] for c in r["failed_ids"]) or "none")
    if args.json:
        args.json.write_text(json.dumps(r, indent=1))
    if rows is not None:
        from spirob.sampling import sample_conditions
        from swim_demos.report import expert_coverage

        specs = sample_conditions(r["task"], "test", n=r["n"], seed=r["draw"])
        try:
            table = expert_coverage(rows, specs, set(r["failed_ids"]))
        except ValueError as exc:
            print(f"--eval {args.eval}: {exc}", file=sys.stderr)
            return 2
        print(f"\n{args.eval}: the policy's successes where the expert grasps / misses")
        print("| target | expert grasps: policy | expert misses: policy |\n|---|---|---|")
        cells = [*sorted(table.items()), ("all", {k: [sum(v[k][0] for v in table.values()),
                                                      sum(v[k][1] for v in table.values())]
                                                  for k in ("expert grasps", "expert misses")})]
        for shape, c in cells:
            print(f"| {shape.replace('_', ' ')} | {c['expert grasps'][0]}/{c['expert grasps'][1]} | "
                  f"{c['expert misses'][0]}/{c['expert misses'][1]} |")
    return 0


def _saved_bound(ap: argparse.ArgumentParser, args: argparse.Namespace) -> dict:
    """A bound from ``--json``, checked to be the one the other arguments ask for."""
    where = f"--bound {args.bound}"
    try:
        r = json.loads(args.bound.read_text())
    except FileNotFoundError:
        ap.error(f"{where}: no such file")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        ap.error(f"{where}: not a bound written by --json ({exc})")
    if not isinstance(r, dict) or r.get("available") is False:
        ap.error(f"{where}: not a bound written by --json" + (f" ({r.get('reason')})" if isinstance(r, dict) else ""))
    missing = [k for k in ("task", "expert", "draw", "n", "successes", "failed_ids", "per_target_shape") if k not in r]
    if missing:
        ap.error(f"{where}: has no {', '.join(missing)} (written by an older version? measure it again with --json)")
    for flag, key, given in (("--task", "task", args.task), ("--expert", "expert", args.expert),
                             ("--draw", "draw", args.draw), ("--conditions", "n", args.conditions)):
        if given is not None and given != r[key]:
            ap.error(f"{where}: measured with {key} {r[key]!r}, not the {flag} {given!r} asked for")
    return r


def _eval_rows(ap: argparse.ArgumentParser, path: Path, task: str) -> list[dict]:
    """The rows of ``task`` in a results.jsonl; a line that is not JSON is named."""
    rows = []
    for k, line in enumerate(path.read_text().splitlines(), start=1):
        try:
            row = json.loads(line) if line.strip() else None
        except json.JSONDecodeError as exc:
            ap.error(f"--eval {path}: line {k}: not JSON ({exc.msg})")
        if isinstance(row, dict) and row.get("task") == task:
            rows.append(row)
    return rows


if __name__ == "__main__":
    sys.exit(main())
