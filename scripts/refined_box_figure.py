"""Draw docs/images/refined_box_grasps.png (run by hand, ~3 min on one core): test boxes the
canonical grasp search misses — the end of its best rollout of 60 samples (top) against the refined
expert's verified grasp (bottom), cropped round the box (docs/tasks.md, "Refined grasps").

    MUJOCO_GL=egl .venv/bin/python scripts/refined_box_figure.py [--boxes 46 52 64 92] [--out PNG]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

CROP_PX = 36  # half-size of the crop round the target, in frame pixels
TILE_PX = 216
SAMPLES = 60  # the canonical search's samples before the refined expert would refine


def _label(img: np.ndarray, text: str, y: int = 14) -> None:
    cv2.putText(img, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)


def final_tile(env, spec, commands: np.ndarray) -> np.ndarray:
    """Roll ``commands`` out with rendering; the last frame cropped round the target, judged."""
    from spirob.success import evaluate

    env.reset(spec)
    for u in commands:
        obs = env.step(u)
    res = evaluate(spec, env.body_state())
    img = cv2.cvtColor(np.asarray(obs.image), cv2.COLOR_RGB2BGR)
    u, v = env.project(np.array([[spec.target.x, spec.target.y]]), z=spec.target.height)[0]
    u, v = int(u * img.shape[1]), int(v * img.shape[0])
    crop = img[max(0, v - CROP_PX):v + CROP_PX, max(0, u - CROP_PX):u + CROP_PX]
    tile = cv2.resize(crop, (TILE_PX, TILE_PX), interpolation=cv2.INTER_NEAREST).copy()
    _label(tile, f"{res.metrics['wrap_deg']:.0f} deg, {res.metrics['contact_links']:.0f} links")
    return tile


def canonical_best(spec) -> np.ndarray:
    """The best-scoring of ``SAMPLES`` canonical profiles, cut at its best step."""
    from swim_demos import sim
    from swim_demos.experts.grasping import CanonicalGraspingExpert, grasp_score
    from swim_demos.experts.search import rollout

    family = CanonicalGraspingExpert().profiles(spec)
    rng, env = np.random.default_rng(0), sim.physics_env()
    best, best_seq = -np.inf, None
    for _ in range(SAMPLES):
        seq = family.build(family.sample(rng))
        _, score, step = rollout(env, spec, seq, grasp_score, True, 3)
        if score > best:
            best, best_seq = score, seq[: step + 1]
    return best_seq


def main(argv: list[str] | None = None) -> int:
    from spirob.env import SpiRobEnv
    from spirob.sampling import get_condition
    from swim_demos.experts.base import ExpertPlanError
    from swim_demos.experts.grasping import RefinedGraspingExpert
    from swim_demos.generate import condition_seed

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boxes", type=int, nargs="+", default=[46, 52, 64, 92], help="grasping test indices")
    ap.add_argument("--out", type=Path, default=Path("docs/images/refined_box_grasps.png"))
    args = ap.parse_args(argv)
    env = SpiRobEnv(render=True)
    gap = np.full((4, TILE_PX, 3), 255, np.uint8)
    columns = []
    for i in args.boxes:
        spec = get_condition("grasping", "test", i)
        top = final_tile(env, spec, canonical_best(spec))
        try:
            (seq,) = RefinedGraspingExpert().plan(spec, np.random.default_rng(condition_seed(0, spec.condition_id)), n=1)
            bottom = final_tile(env, spec, seq)
        except ExpertPlanError:
            bottom = np.full_like(top, 255)
            _label(bottom, "no grasp")
        column = np.concatenate([top, gap, bottom])
        _label(column, f"test {i:04d}", y=TILE_PX - 6)
        columns += [column, np.full((column.shape[0], 4, 3), 255, np.uint8)]
        print(f"test {i:04d} done", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), np.concatenate(columns[:-1], axis=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
