"""``swim-flow world ...``: render a condition, list/write sampled specs, draw a contact sheet.

    swim-flow world render --task grasping --split test --index 3 --out scene.png
    swim-flow world render --spec scene.yaml --out scene.png [--hold 0.1 0 --steps 20]
    swim-flow world sample --task reaching --split train [--n 5] [--out specs/]
    swim-flow world contact-sheet --out docs/images/world_contact_sheet.png

Heavy imports (MuJoCo, matplotlib) live inside the handlers so ``swim-flow --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from swim_flow.errors import UserError, error_line

TASKS = ("packing", "reaching", "grasping")
SPLITS = ("train", "test")


def register(subparsers: Any) -> None:
    """Add the ``world`` command group to the swim-flow CLI."""
    p = subparsers.add_parser("world", help="the SpiRob world: render scenes, sample conditions")
    sub = p.add_subparsers(dest="world_command", metavar="{render,sample,contact-sheet}")
    sub.required = True

    r = sub.add_parser("render", help="render one condition (sampled or from a spec file) to a PNG")
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--task", choices=TASKS, help="task of a sampled condition")
    src.add_argument("--spec", help="scene spec file (.yaml/.yml/.json)")
    r.add_argument("--split", choices=SPLITS, default="train")
    r.add_argument("--index", type=int, default=0, help="condition index within the split")
    r.add_argument("--seed", type=int, default=0, help="sampler seed")
    r.add_argument("--out", required=True, help="output PNG")
    r.add_argument("--size", type=int, default=256, help="image side in pixels (default 256)")
    r.add_argument("--hold", type=float, nargs=2, metavar=("LEFT", "RIGHT"), default=None,
                   help="torques (N m) to hold before rendering, e.g. to show a curl")
    r.add_argument("--steps", type=int, default=20, help="control steps (0.1 s) to hold --hold")
    r.set_defaults(func=_render)

    s = sub.add_parser("sample", help="list the sampled conditions of a split, or write them as YAML")
    s.add_argument("--task", choices=TASKS, required=True)
    s.add_argument("--split", choices=SPLITS, required=True)
    s.add_argument("--n", type=int, default=None, help="number of conditions (default: the paper's count)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--phrasing", choices=("train", "heldout"), default="train",
                   help="instruction templates: training ones or held-out wording")
    s.add_argument("--out", default=None, help="directory to write <condition_id>.yaml files into")
    s.set_defaults(func=_sample)

    c = sub.add_parser("contact-sheet", help="a few rendered scenes per task in one image")
    c.add_argument("--out", required=True, help="output PNG")
    c.add_argument("--per-task", type=int, default=4, help="scenes per task (default 4)")
    c.add_argument("--split", choices=SPLITS, default="train")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--size", type=int, default=256)
    c.set_defaults(func=_contact_sheet)


def _error(command: str, message: str) -> int:
    """Same line as ``swim_flow.cli`` prints for a user error (kept here: the handler's callers
    that bypass ``swim-flow`` get it too)."""
    print(error_line(f"swim-flow world {command}", message), file=sys.stderr)
    return 2


def _check_index(task: str, split: str, index: int, option: str = "--index") -> None:
    """Refuse a condition index outside the split (the paper's condition counts)."""
    from spirob.sampling import default_count

    n = default_count(task, split)
    if not 0 <= index < n:
        value = index if option == "--index" else index + 1
        raise UserError(f"{option} {value}: the {task} {split} split has {n} conditions (indices 0 to {n - 1})")


def _load_spec(args: argparse.Namespace):
    from spirob.sampling import get_condition
    from spirob.scene import SceneSpec

    if args.spec:
        return SceneSpec.load(args.spec)
    _check_index(args.task, args.split, args.index)
    return get_condition(args.task, args.split, args.index, seed=args.seed)


def _save_png(image, path: str | Path) -> Path:
    import matplotlib.image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, image)
    return path


def _render(args: argparse.Namespace) -> int:
    import numpy as np

    try:
        spec = _load_spec(args)
    except (UserError, ValueError) as exc:  # a bad spec file (SceneSpecError), index or option
        return _error("render", str(exc))
    from spirob.env import SpiRobEnv

    try:
        env = SpiRobEnv(render=True, image_size=args.size)
        obs = env.reset(spec)
        image = obs.image
        if args.hold is not None:
            u = np.asarray(args.hold, dtype=float)
            env.validate_command(u)
            for _ in range(max(0, args.steps)):
                obs = env.step(u)
            image = obs.image
        out = _save_png(image, args.out)
        env.close()
    except (ValueError, RuntimeError) as exc:
        return _error("render", str(exc))
    print(f"{spec.condition_id or Path(args.spec).name}: {spec.instruction!r} -> {out}")
    return 0


def _sample(args: argparse.Namespace) -> int:
    from spirob.sampling import sample_conditions

    try:
        specs = sample_conditions(args.task, args.split, n=args.n, seed=args.seed, phrasing=args.phrasing)
    except (ValueError, RuntimeError) as exc:
        return _error("sample", str(exc))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for spec in specs:
            spec.save(out / f"{spec.condition_id}.yaml")
        print(f"wrote {len(specs)} {args.task} {args.split} specs to {out}")
        return 0
    for spec in specs:
        if spec.target is not None:
            t = spec.target
            detail = f"target {t.name} at ({t.x:+.3f}, {t.y:+.3f}) size {t.size:.3f}, {len(spec.objects) - 1} distractors"
        else:
            import math

            bend = math.degrees(sum(spec.robot.reset_joints))
            detail = f"direction {spec.direction.value}, reset bend {bend:+.0f} deg"
        print(f"{spec.condition_id}  {spec.instruction!r:48s} {detail}")
    return 0


def _contact_sheet(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spirob.env import SpiRobEnv
    from spirob.sampling import get_condition

    if args.per_task < 1:
        return _error("contact-sheet", "--per-task: must be at least 1")
    for task in TASKS:  # scenes 0 .. per_task-1 of each task must exist in the split
        _check_index(task, args.split, args.per_task - 1, "--per-task")
    env = SpiRobEnv(render=True, image_size=args.size)
    n = args.per_task
    fig, axes = plt.subplots(len(TASKS), n, figsize=(2.6 * n, 2.9 * len(TASKS)), squeeze=False)
    for row, task in enumerate(TASKS):
        for col in range(n):
            spec = get_condition(task, args.split, col, seed=args.seed)
            image = env.reset(spec).image
            ax = axes[row][col]
            ax.imshow(image)
            ax.set_title(f"{spec.instruction}\n{spec.condition_id}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    env.close()
    print(f"contact sheet of {n * len(TASKS)} {args.split} scenes -> {out}")
    return 0
