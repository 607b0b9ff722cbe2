"""Which demonstrations a torque ceiling breaks (run by hand): every episode of a task whose commands
exceed the ceiling is replayed from its condition twice, as demonstrated and clipped at the ceiling,
and the grasps that the clipping undoes are counted per target shape (docs/policy.md, "A
twenty-third lever"). The default ceiling is what BOUNDS_Q99 lets a policy trained on the mirrored
data send: the larger of the two drives' q99.

    MUJOCO_GL=egl .venv/bin/python scripts/clipped_replay.py --data data/demos_canonical
        [--task grasping] [--ceiling 0.138]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from spirob.scene import SceneSpec
    from swim_demos.sim import physics_env, rollout

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="a demonstration dataset directory")
    ap.add_argument("--task", default="grasping", choices=["packing", "reaching", "grasping"])
    ap.add_argument("--ceiling", type=float, default=None, help="N m (default: the data's larger q99)")
    args = ap.parse_args(argv)
    index, stats = args.data / "episodes.jsonl", args.data / "stats.json"
    if not index.is_file() or not stats.is_file():
        ap.error(f"--data {args.data}: not a demonstration dataset (no episodes.jsonl / stats.json)")
    ceiling = args.ceiling if args.ceiling is not None else max(json.loads(stats.read_text())["commands"]["q99"])
    env, specs = physics_env(), {}
    shapes: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    lost_per_condition: collections.Counter = collections.Counter()
    n_task = 0
    for line in index.read_text().splitlines():
        ep = json.loads(line)
        if ep["task"] != args.task:
            continue
        n_task += 1
        commands = np.load(args.data / ep["path"] / "commands.npy")
        if not (commands > ceiling).any():
            continue
        cid = ep["condition_id"]
        if cid not in specs:
            specs[cid] = json.loads((args.data / "conditions" / cid / "condition.json").read_text())["spec"]
        spec = SceneSpec.from_dict(specs[cid])
        target = next((o["shape"] for o in specs[cid]["objects"] if o.get("role") == "target"), "-")
        as_shown = rollout(spec, commands, env).success
        clipped = rollout(spec, np.minimum(commands, ceiling), env).success
        shapes[target].update(above=1, succeeded=as_shown, lost=as_shown and not clipped)
        lost_per_condition[cid] += as_shown and not clipped
    print(f"{args.task}: {n_task} episodes; ceiling {ceiling:.4f} N m")
    print(f"{'target':<20}{'above':>7}{'succeed':>9}{'lost':>6}")
    for shape, c in sorted(shapes.items()):
        print(f"{shape:<20}{c['above']:>7}{c['succeeded']:>9}{c['lost']:>6}")
    total = sum(shapes.values(), collections.Counter())
    print(f"{'all':<20}{total['above']:>7}{total['succeeded']:>9}{total['lost']:>6}")
    hit = sorted(v for v in lost_per_condition.values() if v)
    print(f"conditions with a lost demonstration: {len(hit)} (lost per condition: {hit})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
