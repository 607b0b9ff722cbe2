"""The twin plant: a second MuJoCo SpiRob with the twin's frozen dynamics, run against the wall clock.

Why a separate plant and not the nominal ``SpiRobEnv`` stepping 0.1 s per command: a real robot does
not wait. Here physics advances in 2 ms steps to follow the wall clock; the motor torques the ODrive
device receives are applied after the command delay (+ jitter) through a first-order actuator lag,
scaled by each motor's torque-constant error, and held until the next command arrives. A wake-up
that finds the plant more than ``overrun_s`` behind the wall clock is an **overrun**: it is counted,
and the lost time is dropped rather than simulated in a burst.

Encoders read the spool, not the tendon: spool-side length equals the tendon length while the motor
pulls; with (almost) no torque the spool may lag the tendon by up to the tendon slack (a backlash
that the next pull re-takes). Positions are quantised to the encoder's counts per turn.

The plant implements the ``MotorPlant`` protocol of ``swim_twin.odrive_device`` and is thread-safe:
the device thread, the camera thread and the experimenter channel all hold ``self.lock``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Callable

import mujoco
import numpy as np

from spirob.camera import RenderStyle
from spirob.env import SpiRobEnv
from spirob.model import SpiRobParams
from spirob.scene import SceneSpec
from spirob.success import SuccessResult, evaluate

from .config import TwinConfig

#: Torque below which a tendon counts as slack (N m at the spool; ~0.6 N of tension at 8 mm).
SLACK_TORQUE = 0.005
#: A motor mounted with its encoder at an arbitrary angle: turns read at the straight pose.
ENCODER_MOUNT_TURNS = (3.217, -1.804)


@dataclass
class PlantStats:
    """Wall-clock bookkeeping (reported by the twin node and the benchmark)."""

    steps: int = 0
    wakeups: int = 0
    overruns: int = 0
    lost_s: float = 0.0
    busy_s: float = 0.0  # time spent stepping physics
    started: float = 0.0

    def as_dict(self) -> dict:
        wall = max(time.monotonic() - self.started, 1e-9) if self.started else 0.0
        return {"steps": self.steps, "wakeups": self.wakeups, "overruns": self.overruns,
                "lost_s": round(self.lost_s, 4), "busy_fraction": round(self.busy_s / wall, 4) if wall else 0.0,
                "sim_s": round(self.steps * 0.002, 3), "wall_s": round(wall, 3)}


def twin_params(cfg: TwinConfig, nominal: SpiRobParams | None = None) -> SpiRobParams:
    """The nominal robot with the twin's contact friction; per-joint/tendon changes are patched in."""
    p = nominal or SpiRobParams()
    kt = float(cfg.d("torque_constant_scale").max())
    # the drive must deliver the torque-constant error above the nominal range, not clip it
    return replace(p, friction=p.friction * cfg.dynamics["contact_friction_scale"].scalar,
                   torque_max=p.torque_max * max(kt, 1.0) * 1.05)


def twin_style(cfg: TwinConfig, nominal: RenderStyle | None = None) -> RenderStyle:
    """The lab's light: the nominal room with the twin's light level and direction."""
    st = nominal or RenderStyle()
    look = TwinConfig.plain(cfg.look)
    scale = float(look.get("light_scale", 1.0))
    return replace(st, light_diffuse=tuple(min(1.0, c * scale) for c in st.light_diffuse),
                   light_dir=tuple(look.get("light_dir", st.light_dir)))


class TwinPlant:
    """Wall-clock physics of the twin robot and the objects a trial laid out."""

    def __init__(self, cfg: TwinConfig, scene_transform: Callable[[str], str] | None = None,
                 nominal: SpiRobParams | None = None, style: RenderStyle | None = None,
                 overrun_s: float = 0.010, tick_s: float = 0.004) -> None:
        self.cfg = cfg
        self.nominal = (nominal or SpiRobParams()).validate()
        self.params = twin_params(cfg, self.nominal)
        self.env = SpiRobEnv(self.params, render=False, style=style or twin_style(cfg),
                             scene_transform=scene_transform)
        self.lock = threading.RLock()
        self.stats = PlantStats()
        self.overrun_s, self.tick_s = overrun_s, tick_s
        self.spec: SceneSpec | None = None
        self._rng = np.random.default_rng(cfg.seed)
        self._kt = cfg.d("torque_constant_scale")
        self._lag = cfg.d("actuator_lag_s")
        self._slack = cfg.d("tendon_slack_m")
        self._delay = cfg.dynamics["command_delay_s"].scalar
        self._jitter = cfg.dynamics["command_jitter_s"].scalar
        self._cpt = cfg.encoder_counts_per_turn
        self._pending: list[deque] = [deque(), deque()]  # (apply_at_monotonic, torque) per axis
        self._commanded = np.zeros(2)
        self._applied = np.zeros(2)  # after lag
        self._spool_len = np.zeros(2)
        self._zero_len = np.zeros(2)
        self._prev_turns = np.zeros(2)
        self._vel = np.zeros(2)
        self._thread: threading.Thread | None = None
        self._running = threading.Event()

    # ------------------------------------------------------------------ trials
    def layout(self, spec: SceneSpec, placement_seed: int | None = None) -> SceneSpec:
        """Lay out a trial: objects where a person puts them (spec pose + hand-placement error)."""
        actual = self._placed(spec, placement_seed)
        with self.lock:
            self.env.reset(actual)
            self.spec = actual
            self._patch_model()
            self._reset_actuation()
        return actual

    def reset(self) -> None:
        """Put the robot back in its reset pose (objects stay where they are)."""
        with self.lock:
            if self.spec is None:
                raise RuntimeError("TwinPlant.reset: no trial laid out yet")
            self.env.reset(self.spec)
            self._reset_actuation()

    def _placed(self, spec: SceneSpec, seed: int | None) -> SceneSpec:
        pos = self.cfg.placement["position_error_m"].scalar
        yaw = math.radians(self.cfg.placement["yaw_error_deg"].scalar)
        rng = np.random.default_rng([self.cfg.seed, 0 if seed is None else int(seed)])
        for _ in range(20):
            objs = tuple(replace(o, x=o.x + rng.uniform(-pos, pos), y=o.y + rng.uniform(-pos, pos),
                                 yaw=o.yaw + rng.uniform(-yaw, yaw)) for o in spec.objects)
            candidate = replace(spec, objects=objs)
            try:
                return candidate.validate()
            except ValueError:
                continue  # an error that would put an object on the robot: a person would not
        return spec

    def _patch_model(self) -> None:
        """Per-joint stiffness/damping and per-tendon friction of this twin (absolute, idempotent)."""
        m, idx, p = self.env.model, self.env._built.index, self.params
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{j}") for j in range(p.n_joints)]
        m.jnt_stiffness[jids] = p.stiffness() * self.cfg.d("joint_stiffness_scale")
        m.dof_damping[idx.joint_dof] = p.damping() * self.cfg.d("joint_damping_scale")
        m.tendon_frictionloss[idx.tendons] = p.tendon_frictionloss * self.cfg.d("tendon_friction_scale")

    def _reset_actuation(self) -> None:
        for q in self._pending:
            q.clear()
        self._commanded[:] = 0.0
        self._applied[:] = 0.0
        self.env.data.ctrl[:] = 0.0
        L = self.env.tendon_lengths().astype(float)
        self._spool_len[:] = L
        if not self._zero_len.any():
            self._zero_len[:] = L + np.asarray(ENCODER_MOUNT_TURNS) * 2 * math.pi * self.params.spool_radius
        self._prev_turns = self._turns()
        self._vel[:] = 0.0

    # ------------------------------------------------------------------ MotorPlant
    def set_motor_torque(self, axis: int, torque: float) -> None:
        """The drive was told ``torque`` (N m): it takes effect after the command delay."""
        delay = self._delay + self._rng.uniform(-self._jitter, self._jitter)
        with self.lock:
            q = self._pending[axis]
            q.append((time.monotonic() + max(delay, 0.0), float(torque)))
            while len(q) > 64:
                q.popleft()

    def motor_state(self, axis: int) -> tuple[float, float]:
        """Encoder estimate of motor ``axis``: (turns, turns/s), quantised like the real encoder."""
        with self.lock:
            return float(self._quantise(self._turns()[axis])), float(self._vel[axis])

    def _turns(self) -> np.ndarray:
        return (self._zero_len - self._spool_len) / (2 * math.pi * self.params.spool_radius)

    def _quantise(self, turns: float) -> float:
        return round(turns * self._cpt) / self._cpt

    # ------------------------------------------------------------------ physics
    def step(self, n: int, now: float) -> None:
        """Advance ``n`` physics steps whose commands are those due by wall time ``now``."""
        m, d, dt = self.env.model, self.env.data, self.params.timestep
        act = self.env._built.index.actuators
        alpha = 1.0 - np.exp(-dt / self._lag)
        for k in range(2):
            q = self._pending[k]
            while q and q[0][0] <= now:
                self._commanded[k] = q.popleft()[1]
        target = self._commanded * self._kt
        lo, hi = m.actuator_ctrlrange[act, 0], m.actuator_ctrlrange[act, 1]
        for _ in range(n):
            self._applied += alpha * (target - self._applied)
            d.ctrl[act] = np.clip(self._applied, lo, hi)
            mujoco.mj_step(m, d)
        self.stats.steps += n
        L = self.env.tendon_lengths().astype(float)
        taut = self._applied > SLACK_TORQUE
        self._spool_len = np.where(taut, L, np.clip(self._spool_len, L - self._slack, L))
        turns = self._turns()
        span = n * dt
        self._vel = 0.7 * self._vel + 0.3 * (turns - self._prev_turns) / span if span > 0 else self._vel
        self._prev_turns = turns

    def start(self) -> None:
        """Run physics against the wall clock in a background thread."""
        if self.spec is None:
            raise RuntimeError("TwinPlant.start: lay out a trial first")
        self._running.set()
        self.stats = PlantStats(started=time.monotonic())
        self._thread = threading.Thread(target=self._loop, name="twin-physics", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _loop(self) -> None:
        dt = self.params.timestep
        sim_wall = time.monotonic()  # wall time the simulation has reached
        while self._running.is_set():
            now = time.monotonic()
            behind = now - sim_wall
            self.stats.wakeups += 1
            if behind > self.overrun_s:
                self.stats.overruns += 1
                lost = behind - self.overrun_s
                self.stats.lost_s += lost
                sim_wall += lost  # do not simulate missed time in a burst
            n = int((now - sim_wall) / dt)
            if n > 0:
                t0 = time.perf_counter()
                with self.lock:
                    self.step(n, now)
                self.stats.busy_s += time.perf_counter() - t0
                sim_wall += n * dt
            time.sleep(max(0.0, self.tick_s - (time.monotonic() - now)))

    # ------------------------------------------------------------------ what a referee sees
    def verdict(self) -> SuccessResult:
        """The referee's judgement of the twin's true state (the existing success checks)."""
        with self.lock:
            if self.spec is None:
                raise RuntimeError("TwinPlant.verdict: no trial laid out")
            return evaluate(self.spec, self.env.body_state())

    def truth(self) -> dict:
        """True backbone, object poses and tendon lengths: for the referee and the recording only."""
        with self.lock:
            return {"backbone": self.env.backbone().copy(), "objects": self.env.object_poses().copy(),
                    "tendon_lengths": self.env.tendon_lengths().copy(), "applied_torque": self._applied.copy(),
                    "time": float(self.env.data.time)}

    def copy_state(self, data: mujoco.MjData) -> None:
        """Copy the current physics state into ``data`` (the camera renders from its own copy)."""
        with self.lock:
            data.qpos[:] = self.env.data.qpos
            data.qvel[:] = self.env.data.qvel
            data.mocap_pos[:] = self.env.data.mocap_pos
            data.mocap_quat[:] = self.env.data.mocap_quat
            data.time = self.env.data.time

    @property
    def model(self) -> mujoco.MjModel:
        return self.env.model
