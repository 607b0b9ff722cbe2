"""The one place swim_demos touches the SpiRob world (spirob.env / spirob.success).

Experts roll out with ``rollout`` (a per-process physics-only env, no renderer); the generator
replays with a rendering env through ``reset``/``step``. Both use default ``SpiRobParams``, so an
expert's verified rollout and the recorded replay are the same simulation.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


@dataclass(frozen=True)
class Obs:
    """What gets recorded per step."""

    image: np.ndarray | None
    tendons: np.ndarray
    anchors: np.ndarray
    backbone: np.ndarray


_PHYSICS: dict[str, Any] = {}


def make_env(render: bool) -> Any:
    from spirob.env import SpiRobEnv

    return SpiRobEnv(render=render)


def physics_env() -> Any:
    """A cached render-free env for this process (experts' rollouts)."""
    if "env" not in _PHYSICS:
        _PHYSICS["env"] = make_env(render=False)
    return _PHYSICS["env"]


def torque_range(env: Any | None = None) -> tuple[float, float]:
    env = env or physics_env()
    return float(env.command_low.max()), float(env.command_high.min())


def _obs(o: Any) -> Obs:
    return Obs(o.image, np.asarray(o.tendon_lengths, np.float32), np.asarray(o.anchors, np.float32),
               np.asarray(o.backbone, np.float32))


def reset(env: Any, spec: Any) -> Obs:
    return _obs(env.reset(spec))


def step(env: Any, command: np.ndarray) -> Obs:
    return _obs(env.step(np.asarray(command, np.float64)))


def evaluate(env: Any, spec: Any) -> Any:
    """``spirob.success.evaluate`` on the env's current body state."""
    from spirob.success import evaluate as _evaluate

    return _evaluate(spec, env.body_state())


def rollout(spec: Any, commands: np.ndarray, env: Any | None = None) -> Any:
    """Apply a (T, 2) command sequence from reset without rendering; the final SuccessResult."""
    env = env or physics_env()
    env.reset(spec)
    for u in np.asarray(commands, np.float64):
        env.step(u)
    return evaluate(env, spec)
