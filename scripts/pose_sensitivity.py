"""How narrow a grasp is in the target's pose (run by hand): every grasping demonstration of a
dataset is replayed on its own condition with the target turned (and, separately, moved sideways)
by a few offsets, and the share that still grasps is printed per target shape; with ``--policy``
the policy is also rolled out (virtually, seed 0) on each demonstrated condition at the same
offsets. Why: a policy reads a 4-px box at 112 px, so what a demonstration teaches must tolerate
the yaw it gets wrong (docs/policy.md, "The expert's reach bounds the policy's grasps").

With ``--command-trials N`` each demonstration is also replayed on the pose as given with N command
perturbations of the robust expert's size (``swim_demos.experts.search.perturbations``: AR(1) noise,
a gain on both drives; the same N draws for every demonstration), its last command held
``robust_extend`` steps longer and the grasp judged at the end: how wide the grasp is in command
space, the way a policy's commands miss it. Conditions the refined expert solved (their search's
successes came from command-space refinement) get rows of their own.

    MUJOCO_GL=egl .venv/bin/python scripts/pose_sensitivity.py --data data/demos_canonical
        [--shape rectangular_prism] [--turns -20,-10,-5,5,10,20] [--shifts 3,6] [--policy checkpoints/swim_vla]
        [--command-trials 8]
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _refined(meta: dict) -> bool:
    """Whether some of the condition's search successes came from command-space refinement (the
    refined expert's fallback, which only starts where the profiles found no grasp)."""
    extra = (meta.get("search") or {}).get("extra") or {}
    return bool(extra.get("from_refine"))


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from spirob.scene import SceneSpec, SceneSpecError
    from swim_demos.experts.search import SearchConfig, held_longer, perturbations, perturbed
    from swim_demos.sim import physics_env, rollout, torque_range

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="a demonstration dataset directory")
    ap.add_argument("--shape", action="append", default=None,
                    help="target shape(s) to measure (repeatable; default: every grasped shape)")
    ap.add_argument("--turns", type=_floats, default=[-20, -10, -5, 5, 10, 20], help="deg, comma-separated")
    ap.add_argument("--shifts", type=_floats, default=[3, 6],
                    help="mm across the robot's line of sight to the target, each taken both ways")
    ap.add_argument("--policy", type=Path, default=None, help="also roll this checkpoint out at the turns")
    ap.add_argument("--command-trials", type=int, default=0,
                    help="also replay each demonstration with this many command perturbations (default 0: off)")
    args = ap.parse_args(argv)
    if args.command_trials < 0:
        ap.error(f"--command-trials must be >= 0, got {args.command_trials}")
    conditions = args.data / "conditions"
    if not conditions.is_dir():
        ap.error(f"--data {args.data}: not a demonstration dataset (no conditions/)")
    offsets = [("turn", t) for t in [0.0, *args.turns]] + [("shift", s) for s in args.shifts]

    def moved(spec, kind: str, value: float, sign: int = 1):
        if kind == "turn":
            return spec.with_target_moved(math.radians(value), 0.0, 0.0)
        t = spec.target
        bearing = math.atan2(t.y, t.x) + math.pi / 2  # across the line from the base to the target
        d = sign * value / 1000
        return spec.with_target_moved(0.0, d * math.cos(bearing), d * math.sin(bearing))

    policy = env_render = None
    if args.policy is not None:
        from spirob.env import SpiRobEnv
        from swim_deploy.virtual_rollout import virtual_rollout
        from swim_vla.policy import Policy

        policy, env_render = Policy.load(args.policy), SpiRobEnv(render=True)
    env = physics_env()
    tmin, tmax = torque_range(env)
    search_cfg = SearchConfig(robust_trials=args.command_trials)
    draws = perturbations(search_cfg, np.random.default_rng(0)) if args.command_trials else []
    demos: dict[str, collections.defaultdict] = collections.defaultdict(lambda: collections.defaultdict(list))
    rolled: dict[str, collections.defaultdict] = collections.defaultdict(lambda: collections.defaultdict(list))
    n_cond: collections.Counter = collections.Counter()
    invalid: list[str] = []
    for path in sorted(conditions.glob("grasping-*/condition.json")):
        meta = json.loads(path.read_text())
        if meta.get("status") != "ok" or not meta.get("commands"):
            continue
        spec = SceneSpec.from_dict(meta["spec"])
        if args.shape and spec.target.shape.value not in args.shape:
            continue
        shape = spec.target.shape.value + (" (refined)" if _refined(meta) else "")
        n_cond[shape] += 1
        for cmds in meta["commands"] if draws else []:
            longer = held_longer(cmds, search_cfg.robust_extend)
            demos[shape][("held", 0)].append(rollout(spec, longer, env).success)
            for gain, noise in draws:
                replay = perturbed(longer, gain, noise, (tmin, tmax))
                demos[shape][("commands", 0)].append(rollout(spec, replay, env).success)
        for kind, value in offsets:
            variants = []
            for sign in ((1,) if kind == "turn" else (1, -1)):
                try:
                    variants.append(moved(spec, kind, value, sign))
                except SceneSpecError as exc:  # moved into the body or another object: not a scene
                    invalid.append(f"{spec.condition_id} {kind} {sign * value:+g}: {exc}")
            for v in variants:
                for cmds in meta["commands"]:
                    demos[shape][(kind, value)].append(rollout(v, np.asarray(cmds), env).success)
                if policy is not None and kind == "turn":
                    rolled[shape][(kind, value)].append(virtual_rollout(policy, v, env_render, seed=0).success)
    if not n_cond:
        print("no demonstrated grasping conditions matched", file=sys.stderr)
        return 1
    head = " | ".join(f"{k} {v:+g}{' deg' if k == 'turn' else ' mm'}" for k, v in offsets)
    columns = list(offsets)
    if draws:
        head += f" | held {search_cfg.robust_extend} steps longer | commands perturbed ({len(draws)} each)"
        columns += [("held", 0), ("commands", 0)]
    print(f"| target | conditions | {head} |\n|---|---|{'---|' * len(columns)}")
    for shape in sorted(n_cond):
        row = " | ".join(f"{np.mean(demos[shape][o]):.2f}" for o in columns)
        print(f"| {shape}: demonstrations that grasp | {n_cond[shape]} | {row} |")
        if policy is not None:
            row = " | ".join(f"{np.mean(rolled[shape][o]):.2f}" if rolled[shape][o] else "-" for o in offsets)
            print(f"| {shape}: policy grasps | {n_cond[shape]} | {row} |")
    for line in invalid:
        print(f"skipped (the move leaves no valid scene): {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
