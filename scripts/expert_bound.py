"""An expert's test bound (run by hand): one planned sequence per held-out test condition, rolled
out and checked again, per target shape — the upper bound a policy trained on that expert's
demonstrations is measured against (docs/tasks.md). With ``--eval`` a policy's results on the same
draw are split by whether the expert grasps each condition (docs/policy.md, "The expert's reach
bounds the policy's grasps").

    MUJOCO_GL=egl .venv/bin/python scripts/expert_bound.py --expert refined [--task grasping]
        [--conditions N] [--workers 2] [--draw K] [--json OUT] [--eval runs/eval/grasping_0/results.jsonl]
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
    ap.add_argument("--task", default="grasping", choices=["packing", "reaching", "grasping"])
    ap.add_argument("--expert", default="default", help="expert name (see `swim-flow demos generate --expert`)")
    ap.add_argument("--conditions", type=int, default=None, help="first N test conditions (default: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--draw", type=int, default=0,
                    help="the test conditions' draw: the --seed of the `swim-flow eval` to compare with (default 0)")
    ap.add_argument("--json", type=Path, default=None, help="write the whole result here")
    ap.add_argument("--eval", type=Path, default=None,
                    help="a `swim-flow eval` results.jsonl of the same draw: its successes split by the expert's")
    args = ap.parse_args(argv)
    rows = None
    if args.eval is not None:
        if not args.eval.is_file():
            ap.error(f"--eval {args.eval}: no such file")
        rows = []
        for k, line in enumerate(args.eval.read_text().splitlines(), start=1):
            try:
                row = json.loads(line) if line.strip() else None
            except json.JSONDecodeError as exc:
                ap.error(f"--eval {args.eval}: line {k}: not JSON ({exc.msg})")
            if isinstance(row, dict) and row.get("task") == args.task:
                rows.append(row)
    if args.expert not in expert_variants(args.task):
        ap.error(f"--expert: {args.task} has no expert {args.expert!r} (known: {', '.join(expert_variants(args.task))})")
    if args.workers < 1 or (args.conditions is not None and args.conditions < 1):
        ap.error("--workers and --conditions must be >= 1")
    r = expert_test_success(args.task, args.conditions, workers=args.workers, expert=args.expert, draw=args.draw)
    print(f"{args.task}, {args.expert} expert: {r['successes']}/{r['n']} test conditions of draw {args.draw} "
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

        specs = sample_conditions(args.task, "test", n=r["n"], seed=args.draw)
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


if __name__ == "__main__":
    sys.exit(main())
