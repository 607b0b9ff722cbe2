"""An expert's test bound (run by hand): one planned sequence per held-out test condition, rolled
out and checked again, per target shape — the upper bound a policy trained on that expert's
demonstrations is measured against (docs/tasks.md).

    MUJOCO_GL=egl .venv/bin/python scripts/expert_bound.py --expert refined [--task grasping]
        [--conditions N] [--workers 2] [--json OUT]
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

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="grasping", choices=["packing", "reaching", "grasping"])
    ap.add_argument("--expert", default="default", help="expert name (see `swim-flow demos generate --expert`)")
    ap.add_argument("--conditions", type=int, default=None, help="first N test conditions (default: all)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="write the whole result here")
    args = ap.parse_args(argv)
    if args.expert not in expert_variants(args.task):
        ap.error(f"--expert: {args.task} has no expert {args.expert!r} (known: {', '.join(expert_variants(args.task))})")
    if args.workers < 1 or (args.conditions is not None and args.conditions < 1):
        ap.error("--workers and --conditions must be >= 1")
    r = expert_test_success(args.task, args.conditions, workers=args.workers, expert=args.expert)
    print(f"{args.task}, {args.expert} expert: {r['successes']}/{r['n']} test conditions "
          f"in {r['seconds'] / 60:.1f} min ({args.workers} workers)")
    if r["per_target_shape"]:
        print("| target | grasped |\n|---|---|")
        for shape, (ok, n) in sorted(r["per_target_shape"].items()):
            print(f"| {shape.replace('_', ' ')} | {ok}/{n} |")
    print("missed:", " ".join(c.rsplit("-", 1)[-1] for c in r["failed_ids"]) or "none")
    if args.json:
        args.json.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
