"""Benchmark of the SpiRob world: physics speed with contacts during a grasp, and frame time.

Run by hand (one core):  OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/world.py
Targets (issue 3): >= 30x real time with contacts during a grasp; <= 12 ms per 256x256 frame.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from spirob.builder import build, clear_cache  # noqa: E402
from spirob.env import SpiRobEnv  # noqa: E402
from spirob.scene import Colour, ObjectSpec, Role, SceneSpec, Shape, Task  # noqa: E402


def grasp_spec(shape: Shape) -> SceneSpec:
    objs = (
        ObjectSpec(shape, Colour.GREEN, 0.28, 0.055, size=0.03, role=Role.TARGET),
        ObjectSpec(Shape.HEXAGONAL_PRISM, Colour.RED, 0.10, -0.20, size=0.03),
        ObjectSpec(Shape.RECTANGULAR_PRISM, Colour.BLUE, 0.35, -0.15, yaw=0.4, size=0.03),
    )
    return SceneSpec(Task.GRASPING, f"grasp the green {shape.value}", objects=objs)


def grasp_commands(env: SpiRobEnv, n: int = 40) -> list[np.ndarray]:
    hi = env.command_high[0]
    return [np.array([min(hi, 0.004 * (k + 1)), 0.0]) for k in range(n)]


def physics_speed(repeats: int) -> None:
    env = SpiRobEnv(render=False)
    print("physics (render=False), ramped left pull wrapping an anchored target, 40 x 0.1 s:")
    for shape in Shape:
        spec = grasp_spec(shape)
        best, ncon = float("inf"), 0
        for _ in range(repeats):
            env.reset(spec)
            cmds = grasp_commands(env)
            t = time.perf_counter()
            steps_with_contact = 0
            for u in cmds:
                env.step(u)
                steps_with_contact += env.data.ncon > 0
            best = min(best, time.perf_counter() - t)
            ncon = steps_with_contact
        sim = len(cmds) * env.params.control_dt
        links = int(env.body_state().target_contacts.sum())
        print(f"  {shape.value:18s} {sim / best:6.1f}x real time  ({best * 1e3 / len(cmds):.2f} ms per 0.1 s command, "
              f"contact in {ncon}/{len(cmds)} commands, {links} links touching at the end)")


def render_speed(frames: int) -> None:
    env = SpiRobEnv(render=True, image_size=256)
    env.reset(grasp_spec(Shape.PENTAGRAM))
    env.render()  # create the context
    for u in grasp_commands(env, 10):
        env.step(u)
    t = time.perf_counter()
    for _ in range(frames):
        env.render()
    dt = (time.perf_counter() - t) / frames
    print(f"render 256x256 (EGL, no shadows/reflections/MSAA): {dt * 1e3:.2f} ms per frame over {frames} frames")
    t = time.perf_counter()
    for u in grasp_commands(env, 20):
        env.step(u)
    print(f"step + render (the dataset path): {(time.perf_counter() - t) / 20 * 1e3:.2f} ms per 0.1 s command")
    env.close()


def build_speed() -> None:
    clear_cache()
    spec = grasp_spec(Shape.PENTAGRAM)
    t = time.perf_counter()
    build(spec)
    cold = time.perf_counter() - t
    t = time.perf_counter()
    build(spec)
    warm = time.perf_counter() - t
    print(f"model build: {cold * 1e3:.1f} ms compile, {warm * 1e3:.2f} ms cached")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()
    build_speed()
    physics_speed(args.repeats)
    render_speed(args.frames)


if __name__ == "__main__":
    main()
