"""Deployment figures, run by hand; one function per figure, ``--only NAME`` picks figures.

    MUJOCO_GL=egl .venv/bin/python benchmarks/deploy.py --only segmentation [--conditions N]
    .venv/bin/python benchmarks/deploy.py --only planning --only latency --trials runs/trials/*

planning / latency: read from ``swim-flow trials`` outputs: SWIM's planning time per trial against
the execution time of the sequence it planned (target p95 <= 1/10), and the direct deployment's
query latency as the dataflow saw it (compute + emulated extra, and the age of the queried frame).

segmentation: every held-out test condition (50 packing, 50 reaching, 100 grasping) laid out on
the physical twin (``TwinPlant.layout``: hand-placement error of the frozen twin config), its
first frame rendered by the twin's camera and JPEG-compressed as its MJPEG stream does, then
``segment`` -> ``estimate_scene`` through the twin's calibration (``configs/calibration/twin.yaml``,
made here with ``swim_hardware.calibration.calibrate`` on the twin if the file is missing).
Errors are against the twin's true placed poses. Targets (issue): centroid p95 <= 2 mm, colour
and shape accuracy >= 99 %.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from spirob.sampling import default_count, get_condition  # noqa: E402
from spirob.scene import SHAPE_NAMES, SceneSpec, Shape, Task  # noqa: E402
from swim_deploy.scene_estimate import (  # noqa: E402
    NOMINAL_OBJECT_HEIGHT, PARALLAX, SceneEstimateError, estimate_scene, height_of, place)
from swim_deploy.segmentation import segment, yaw_error  # noqa: E402

CALIBRATION = ROOT / "configs" / "calibration" / "twin.yaml"
MATCH_RADIUS = 0.015  # m: a detection this close to a true object is that object


# ----- the twin's camera and calibration -----------------------------------------------------
class TwinFrames:
    """First frames of conditions laid out on the twin, as its MJPEG stream delivers them."""

    def __init__(self) -> None:
        from swim_twin.camera import insert_into_scene
        from swim_twin.config import load
        from swim_twin.plant import TwinPlant
        from swim_twin.rig import camera_spec

        self.cfg = load()
        self.cam_spec = camera_spec(self.cfg)
        self.plant = TwinPlant(self.cfg, scene_transform=lambda xml: insert_into_scene(xml, self.cam_spec))
        self._camera = None
        self._model = None

    def camera(self):
        from swim_twin.camera import TwinCamera

        if self._model is not self.plant.model:
            if self._camera is not None:
                self._camera.close()
            self._camera = TwinCamera(self.plant.model, self.cam_spec, seed=0)
            self._model = self.plant.model
        return self._camera

    def frame(self) -> np.ndarray:
        rgb = self.camera().render(self.plant.env.data)
        ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.cam_spec.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])

    def layout(self, spec: SceneSpec, placement_seed: int) -> SceneSpec:
        return self.plant.layout(spec, placement_seed)

    def calibrate(self):
        """A fresh calibration on the twin, as ``swim-flow calibrate --place-board-url`` makes it."""
        from swim_hardware.calibration import BoardPose, Checkerboard, calibrate
        from swim_hardware.cli import view_poses
        from swim_twin.board import BoardPlacement, set_board_pose

        board = Checkerboard()
        spec = get_condition(Task.PACKING, "train", 0)
        self.layout(spec, 0)
        m, d = self.plant.model, self.plant.env.data

        def shot(pose) -> np.ndarray:
            set_board_pose(m, d, BoardPlacement(*(float(v) for v in pose)))
            return self.frame()

        size = ((board.cols + 3) * board.square, (board.rows + 3) * board.square)
        w, h = self.cam_spec.width, self.cam_spec.height
        views = [shot(p) for p in view_poses(15, size, (0.175, 0.0, 0.70), w / h)]
        flats = [BoardPose(0.20, 0.22, 0.003, 0.0, 0.0, 0.0), BoardPose(0.36, -0.05, 0.003, 0.0, 0.0, 90.0)]
        checks = [BoardPose(0.25, -0.25, 0.003, 0.0, 0.0, 30.0)]
        tables = [shot(p) for p in flats]
        check_views = [(shot(p), p) for p in checks]
        set_board_pose(m, d, None)
        return calibrate(views, board, tables, flats, check_views)


def load_calibration(path: Path, frames: TwinFrames):
    from swim_hardware.calibration import Calibration

    if path.is_file():
        return Calibration.load(path), f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}"
    cal = frames.calibrate()
    return cal, (f"made now on the twin (no {path.name}): RMS {cal.rms_px:.2f} px, "
                 f"plane error mean {cal.plane_error_mm['mean']:.2f} mm")


# ----- figures --------------------------------------------------------------------------------
def _pct(v: list[float], q: float) -> float:
    return float(np.percentile(v, q)) if v else float("nan")


def _conditions(n: int | None, split: str = "test") -> list[SceneSpec]:
    out = []
    for task in (Task.PACKING, Task.REACHING, Task.GRASPING):
        count = default_count(task, split) if n is None else min(n, default_count(task, split))
        out += [get_condition(task, split, i) for i in range(count)]
    return out


def figure_segmentation(args: argparse.Namespace) -> dict:
    """Segmentation and scene estimate on the twin's first frames of every test condition."""
    frames = TwinFrames()
    cal, cal_src = load_calibration(Path(args.calibration), frames)
    specs = _conditions(args.conditions, args.split)
    modes: dict[str, Callable] = {
        "parallax (default)": lambda det, truth: height_of(det, PARALLAX, cal),
        f"one nominal {1000 * NOMINAL_OBJECT_HEIGHT:.1f} mm": lambda det, truth: NOMINAL_OBJECT_HEIGHT,
        "measured per object": lambda det, truth: truth.height if truth is not None else NOMINAL_OBJECT_HEIGHT,
    }
    pos = {k: [] for k in modes}
    yaw: dict[Shape, list[float]] = {s: [] for s in Shape}
    size_err: dict[Shape, list[float]] = {s: [] for s in Shape}
    height_err: list[float] = []
    n_obj = colour_ok = shape_ok = missed = spurious = 0
    scenes_ok, target_ok, refused = 0, 0, []
    t_seg, t_est = [], []
    wrong: list[str] = []
    for k, spec in enumerate(specs):
        truth = frames.layout(spec, placement_seed=k)
        img = frames.frame()
        t0 = time.perf_counter()
        dets = segment(img)
        t1 = time.perf_counter()
        try:
            est = estimate_scene(dets, cal, spec.instruction, spec.task)
        except SceneEstimateError as exc:
            est = None
            refused.append(f"{spec.condition_id}: {exc}")
        t2 = time.perf_counter()
        t_seg.append(t1 - t0)
        t_est.append(t2 - t1)
        placed = [place(d, cal, height_of(d, PARALLAX, cal)) for d in dets]
        used: set[int] = set()
        for obj in truth.objects:
            n_obj += 1
            near = [(math.hypot(p.x - obj.x, p.y - obj.y), i) for i, p in enumerate(placed) if i not in used]
            dist, i = min(near, default=(math.inf, -1))
            if dist > MATCH_RADIUS:
                missed += 1
                wrong.append(f"{spec.condition_id}: {obj.name} not found")
                continue
            used.add(i)
            det = dets[i]
            colour_ok += det.colour is obj.colour
            shape_ok += det.shape is obj.shape
            if det.colour is not obj.colour or det.shape is not obj.shape:
                wrong.append(f"{spec.condition_id}: {obj.name} seen as {det.name} ({det.features})")
            for mode, fn in modes.items():
                p = place(det, cal, fn(det, obj))
                pos[mode].append(1000 * math.hypot(p.x - obj.x, p.y - obj.y))
            p = placed[i]
            height_err.append(1000 * (p.height - obj.height))
            size_err[obj.shape].append(1000 * (p.size - obj.size))
            if det.shape is obj.shape:
                yaw[obj.shape].append(math.degrees(yaw_error(p.yaw, obj.yaw, obj.shape)))
        spurious += len(dets) - len(used)
        if len(dets) > len(used):
            wrong.append(f"{spec.condition_id}: spurious {[dets[i].name for i in range(len(dets)) if i not in used]}")
        if est is not None:
            scenes_ok += 1
            if spec.task is Task.PACKING:
                target_ok += est.target is None and est.direction is truth.direction
            elif est.target is not None and truth.target is not None:
                target_ok += (est.target.colour, est.target.shape) == (truth.target.colour, truth.target.shape) and \
                    math.hypot(est.target.x - truth.target.x, est.target.y - truth.target.y) < MATCH_RADIUS
    n_scene = len(specs)
    res = {
        "calibration": cal_src, "split": args.split, "scenes": n_scene, "objects": n_obj,
        "colour_accuracy": colour_ok / max(n_obj, 1), "shape_accuracy": shape_ok / max(n_obj, 1),
        "missed": missed, "spurious": spurious, "scenes_estimated": scenes_ok, "targets_right": target_ok,
        "refused": refused, "problems": wrong,
        "centroid_mm": {m: {"p50": _pct(v, 50), "p95": _pct(v, 95), "max": max(v, default=float("nan"))}
                        for m, v in pos.items()},
        "yaw_deg": {s.value: {"n": len(v), "p50": _pct(v, 50), "p95": _pct(v, 95), "max": max(v, default=float("nan"))}
                    for s, v in yaw.items() if s is not Shape.CYLINDER},
        "size_error_mm": {s.value: {"p5": _pct(v, 5), "p50": _pct(v, 50), "p95": _pct(v, 95)}
                          for s, v in size_err.items()},
        "height_error_mm": {"p5": _pct(height_err, 5), "p50": _pct(height_err, 50), "p95": _pct(height_err, 95)},
        "ms_per_frame": {"segment_p50": 1000 * _pct(t_seg, 50), "segment_p95": 1000 * _pct(t_seg, 95),
                         "estimate_p50": 1000 * _pct(t_est, 50), "estimate_p95": 1000 * _pct(t_est, 95)},
    }
    _print_segmentation(res)
    return res


def _print_segmentation(r: dict) -> None:
    ok = lambda good: "ok" if good else "MISSED"  # noqa: E731
    print(f"segmentation on the twin: {r['scenes']} {r['split']} scenes, {r['objects']} objects; "
          f"calibration: {r['calibration']}")
    for key in ("colour", "shape"):
        acc = r[f"{key}_accuracy"]
        print(f"  {key} accuracy{' ' * (7 - len(key))} {100 * acc:6.2f} %   (target >= 99 %: {ok(acc >= 0.99)})")
    print(f"  missed objects    {r['missed']:6d}     spurious detections {r['spurious']} (the robot among them)")
    print(f"  scenes estimated  {r['scenes_estimated']:6d}/{r['scenes']}  right target/direction {r['targets_right']}")
    print("  centroid error, mm (table frame, vs the twin's true placed poses), by how heights are known:")
    print(f"    {'heights':28s} {'p50':>6s} {'p95':>6s} {'max':>6s}")
    for mode, v in r["centroid_mm"].items():
        flag = f"  (target p95 <= 2 mm: {ok(v['p95'] <= 2.0)})" if "default" in mode else ""
        print(f"    {mode:28s} {v['p50']:6.2f} {v['p95']:6.2f} {v['max']:6.2f}{flag}")
    print("  yaw error, deg (table frame, modulo each shape's symmetry):")
    print(f"    {'shape':20s} {'n':>4s} {'p50':>6s} {'p95':>6s} {'max':>6s}")
    for s, v in r["yaw_deg"].items():
        print(f"    {SHAPE_NAMES[Shape(s)]:20s} {v['n']:4d} {v['p50']:6.2f} {v['p95']:6.2f} {v['max']:6.2f}")
    print("  size (circumradius) error, mm:  " + "  ".join(
        f"{SHAPE_NAMES[Shape(s)]} {v['p50']:+.2f} [{v['p5']:+.2f}, {v['p95']:+.2f}]"
        for s, v in r["size_error_mm"].items()))
    he = r["height_error_mm"]
    print(f"  parallax height error, mm:      p50 {he['p50']:+.2f} [p5 {he['p5']:+.2f}, p95 {he['p95']:+.2f}]")
    t = r["ms_per_frame"]
    print(f"  time per 640x480 frame, ms: segment p50 {t['segment_p50']:.1f} / p95 {t['segment_p95']:.1f}; "
          f"scene estimate p50 {t['estimate_p50']:.1f} / p95 {t['estimate_p95']:.1f}")
    for line in r["refused"][:10]:
        print(f"  refused: {line}")
    for line in r["problems"][:20]:
        print(f"  problem: {line}")


def _trial_rows(dirs: list[str]) -> list[dict]:
    rows = []
    for d in dirs:
        p = Path(d) / "results.jsonl"
        if not p.is_file():
            raise SystemExit(f"--trials {d}: no results.jsonl (run swim-flow trials first)")
        rows += [json.loads(line) | {"dir": d} for line in p.read_text().splitlines() if line.strip()]
    return rows


def figure_planning(args: argparse.Namespace) -> dict:
    """SWIM planning time per trial against the execution time it planned (target <= 1/10)."""
    rows = [r for r in _trial_rows(args.trials or []) if r.get("planning_s") is not None]
    if not rows:
        print("planning: no SWIM trials given (--trials DIR of `swim-flow trials --dataflow dataflows/swim.yaml`)")
        return {}
    ratio = [r["planning_s"] / r["execution_s"] for r in rows if r.get("execution_s")]
    out = {"trials": len(rows), "planning_s_p50": _pct([r["planning_s"] for r in rows], 50),
           "planning_s_p95": _pct([r["planning_s"] for r in rows], 95),
           "execution_s_p50": _pct([r["execution_s"] for r in rows if r.get("execution_s")], 50),
           "ratio_p50": _pct(ratio, 50), "ratio_p95": _pct(ratio, 95), "ratio_max": max(ratio) if ratio else None}
    ok = out["ratio_p95"] <= 0.1 if ratio else False
    print(f"== SWIM planning time vs the execution time it plans ({out['trials']} trials)")
    print(f"  planning p50 {out['planning_s_p50']:.2f} s (p95 {out['planning_s_p95']:.2f} s), execution p50 "
          f"{out['execution_s_p50']:.1f} s; planning / execution p50 {out['ratio_p50']:.3f}, p95 "
          f"{out['ratio_p95']:.3f}, max {out['ratio_max']:.3f}  target p95 <= 0.10 {'PASS' if ok else 'MISS'}")
    return out


def figure_latency(args: argparse.Namespace) -> dict:
    """Direct query latency as the dataflow sees it: compute + emulated extra, and the image's age."""
    from swim_flow.rrd import rows as rrd_rows

    total, age, extra = [], [], []
    for r in _trial_rows(args.trials or []):
        if r.get("planning_s") is not None or not Path(r["recording"]).is_file():
            continue  # SWIM trials, or a recording that is gone
        for _, v in rrd_rows(r["recording"], "policy/latency", "Scalars:scalars"):
            total.append(v[2])
            extra.append(v[1])
            age.append(v[3])
    if not total:
        print("latency: no direct trials given (--trials DIR of `swim-flow trials --dataflow dataflows/direct.yaml`)")
        return {}
    out = {"queries": len(total), "total_ms_p50": _pct(total, 50), "total_ms_p99": _pct(total, 99),
           "extra_ms_p50": _pct(extra, 50), "image_age_ms_p50": _pct(age, 50), "image_age_ms_p99": _pct(age, 99),
           "seen_ms_p50": _pct([a + t for a, t in zip(age, total)], 50),
           "seen_ms_p99": _pct([a + t for a, t in zip(age, total)], 99)}
    print(f"== direct query latency as the dataflow sees it ({out['queries']} queries)")
    print(f"  query (compute + extra {out['extra_ms_p50']:.0f} ms) p50 {out['total_ms_p50']:.1f} / p99 "
          f"{out['total_ms_p99']:.1f} ms; image age at the query p50 {out['image_age_ms_p50']:.1f} / p99 "
          f"{out['image_age_ms_p99']:.1f} ms; frame captured -> chunk out p50 {out['seen_ms_p50']:.1f} / p99 "
          f"{out['seen_ms_p99']:.1f} ms")
    return out


def figure_transfer(args: argparse.Namespace) -> dict:
    """SWIM's plan against its execution: the virtual world's verdict on U (from the recording)
    and the referee's on the twin playing the same U open-loop, per cell (runs of one cell add up)."""
    import re

    from swim_flow.rrd import rows as rrd_rows

    cells: dict[str, list[tuple[bool, bool]]] = {}
    for r in _trial_rows(args.trials or []):
        if r.get("planning_s") is None or not Path(r["recording"]).is_file():
            continue  # direct trials, or a recording that is gone
        plans = rrd_rows(r["recording"], "virtual_world/plan", "TextDocument:text")
        if not plans:
            continue
        virtual = bool(json.loads(plans[-1][1][0])["virtual_success"])
        cell = re.sub(r"-from\d+$", "", Path(r["dir"]).name)
        cells.setdefault(cell, []).append((virtual, bool(r["success"])))
    if not cells:
        print("transfer: no SWIM trials given (--trials DIR of `swim-flow trials --dataflow dataflows/swim.yaml`)")
        return {}
    print("| run | virtual success | twin success | planned successes that held on the twin |")
    print("|---|---|---|---|")
    out = {}
    for cell, pairs in sorted(cells.items()):
        v = sum(a for a, _ in pairs)
        t = sum(b for _, b in pairs)
        held = sum(a and b for a, b in pairs)
        out[cell] = {"trials": len(pairs), "virtual": v, "twin": t, "held": held}
        print(f"| {cell} | {v}/{len(pairs)} | {t}/{len(pairs)} | {held}/{v} |")
    return out


FIGURES: dict[str, Callable[[argparse.Namespace], dict]] = {
    "segmentation": figure_segmentation,
    "planning": figure_planning,
    "latency": figure_latency,
    "transfer": figure_transfer,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", action="append", choices=sorted(FIGURES), help="figure(s) to run (default: all)")
    ap.add_argument("--conditions", type=int, default=None, help="first N conditions per task (default: all)")
    ap.add_argument("--split", default="test", choices=("test", "train"),
                    help="conditions to lay out (default test; design choices are checked on train)")
    ap.add_argument("--calibration", default=str(CALIBRATION), help="calibration YAML (made on the twin if missing)")
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    ap.add_argument("--trials", nargs="+", metavar="DIR",
                    help="`swim-flow trials` output directories for the planning and latency figures")
    args = ap.parse_args(argv)
    out = {}
    for name in args.only or list(FIGURES):
        out[name] = FIGURES[name](args)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
