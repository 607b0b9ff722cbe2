"""Host side of the tendon motors: N ODrive axes (firmware 0.6.x, CANSimple) in torque control.

``TorqueDriver`` runs unchanged on a real rig (``socketcan``) and on the twin (``swim_zenoh``):
it arms the axes (Clear_Errors, TORQUE_CONTROL + PASSTHROUGH, CLOSED_LOOP_CONTROL, confirmed by
heartbeats), sends clamped torques, turns encoder estimates into tendon lengths, and watches the
axes: a missing heartbeat for ``heartbeat_timeout`` or any error bit (or an axis that leaves
closed loop) while armed is a *fault* (an axis not heard from yet gets ``arm_timeout`` to
appear). On a fault it at once sends zero torque and IDLE to every axis, and every later
``send_torques`` raises :class:`DriverFault`.

Frames are received by a python-can ``Notifier`` (one per bus) and, with ``log_path``, every
frame sent and received is written by python-can's own ``can.Logger`` (``.log`` = candump
format, ``CanutilsLogWriter``), so the traffic of a run can be replayed with ``can.LogReader``.

Tendon kinematics: the spool winds the tendon in as the motor turns forward, so
``length = home_length + (home_turns - turns) * 2*pi*spool_radius``, where ``home_turns`` is
the first encoder reading after arming (the robot is at its reset pose, whose nominal tendon
lengths ``home_lengths`` are configuration).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import can

from . import protocol as P
from .protocol import AxisState, ControlMode, InputMode

log = logging.getLogger("swim_hardware.odrive.driver")

#: while arming, axes that have not confirmed closed loop are asked again this often (s)
REARM_PERIOD_S = 0.25


class DriverFault(RuntimeError):
    """The motors cannot be trusted any more (lost heartbeat, axis error, left closed loop)."""


class ArmError(DriverFault):
    """The axes did not confirm CLOSED_LOOP_CONTROL in time."""


def _finite(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class DriverConfig:
    """Configuration of the tendon motors; ``names``/``home_lengths`` go with ``node_ids`` one-to-one."""

    node_ids: tuple[int, ...] = (0, 1)
    home_lengths: tuple[float, ...] = (0.4025, 0.4025)  # m: the nominal SpiRob model, straight
    names: tuple[str, ...] = ("left", "right")
    spool_radius: float = 0.008  # m
    torque_min: float = 0.0  # N m
    torque_max: float = 0.15  # N m
    heartbeat_timeout: float = 0.5  # s
    arm_timeout: float = 10.0  # s: controllers (or the twin) may come up after the host; nothing moves before arming

    def __post_init__(self) -> None:
        ids = tuple(self.node_ids)
        if not ids or len(set(ids)) != len(ids) or any(
                isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= P.MAX_NODE_ID for n in ids):
            raise ValueError(f"node_ids must be distinct ints in 0..{P.MAX_NODE_ID}, got {self.node_ids!r}")
        if len(self.home_lengths) != len(ids):
            raise ValueError(f"home_lengths has {len(self.home_lengths)} entries for {len(ids)} node_ids")
        if len(self.names) != len(ids):
            raise ValueError(f"names has {len(self.names)} entries for {len(ids)} node_ids")
        for i, h in enumerate(self.home_lengths):
            if _finite(f"home_lengths[{i}]", h) <= 0:
                raise ValueError(f"home_lengths[{i}] must be > 0 m, got {h!r}")
        if _finite("spool_radius", self.spool_radius) <= 0:
            raise ValueError(f"spool_radius must be > 0 m, got {self.spool_radius!r}")
        if _finite("torque_min", self.torque_min) > _finite("torque_max", self.torque_max):
            raise ValueError(f"torque_min {self.torque_min} is above torque_max {self.torque_max}")
        for name in ("heartbeat_timeout", "arm_timeout"):
            if _finite(name, getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be > 0 s, got {getattr(self, name)!r}")
        object.__setattr__(self, "node_ids", ids)
        object.__setattr__(self, "home_lengths", tuple(float(h) for h in self.home_lengths))
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))


@dataclass
class AxisView:
    """What the host knows about one axis (times are ``time.monotonic()``)."""

    node_id: int
    name: str
    state: Optional[int] = None
    error: int = 0
    procedure_result: Optional[int] = None
    heartbeats: int = 0
    last_heartbeat: Optional[float] = None
    pos_turns: Optional[float] = None
    vel_turns: Optional[float] = None
    last_encoder: Optional[float] = None
    home_turns: Optional[float] = None

    def label(self) -> str:
        return f"{self.name} motor (node {self.node_id})"

    def describe(self) -> str:
        if self.state is None:
            return "no heartbeat received"
        errs = "|".join(P.error_names(self.error)) or "none"
        res = "" if self.procedure_result is None else f", procedure result {_enum_name(P.ProcedureResult, self.procedure_result)}"
        return f"state {P.state_name(self.state)}, error {errs}{res}"


def _enum_name(cls: Any, v: int) -> str:
    try:
        return cls(v).name
    except ValueError:
        return str(v)


@dataclass
class Counters:
    tx: int = 0
    rx: int = 0
    malformed: int = 0
    foreign: int = 0  # well-formed frames of node ids this driver does not drive
    send_errors: int = 0
    malformed_kinds: dict[str, int] = field(default_factory=dict)


class _Receiver(can.Listener):
    def __init__(self, driver: "TorqueDriver") -> None:
        self._driver = driver

    def on_message_received(self, msg: can.Message) -> None:
        self._driver._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self._driver._on_bus_error(exc)


class TorqueDriver:
    """N ODrive axes in torque control on a python-can bus (the caller owns and shuts the bus)."""

    def __init__(self, bus: can.BusABC, config: DriverConfig = DriverConfig(), *,
                 log_path: str | Path | None = None, log_channel: str = "can0") -> None:
        self.bus = bus
        self.config = config
        self.axes = [AxisView(n, name) for n, name in zip(config.node_ids, config.names)]
        self._by_node = {a.node_id: a for a in self.axes}
        self.counters = Counters()
        self._lock = threading.RLock()
        self._log_lock = threading.Lock()
        self._log_channel = log_channel
        self._armed = False
        self._homing = False
        self._fault: Optional[str] = None
        self.fault_at: Optional[float] = None  # time.monotonic() of the fault
        self._closed = False
        self._logged_kinds: set[str] = set()
        self._started = time.monotonic()
        self.log_path = Path(log_path) if log_path else None
        self._writer: Any = None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(self.log_path))
        self._notifier = can.Notifier(bus, [_Receiver(self)], timeout=0.1)
        self._stop = threading.Event()
        self._monitor = threading.Thread(target=self._watch, name="torque-driver-monitor", daemon=True)
        self._monitor.start()

    # ---------------------------------------------------------------- state
    @property
    def n(self) -> int:
        return len(self.axes)

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def fault(self) -> Optional[str]:
        """Why the driver faulted (None while healthy)."""
        return self._fault

    def check(self) -> None:
        """Raise DriverFault if the driver has faulted."""
        if self._fault is not None:
            raise DriverFault(self._fault)

    def tendon_lengths(self) -> Optional[list[float]]:
        """Tendon lengths (m) from the latest encoder estimates; None until every axis is homed."""
        with self._lock:
            if any(a.home_turns is None or a.pos_turns is None for a in self.axes):
                return None
            k = 2 * math.pi * self.config.spool_radius
            return [h + (a.home_turns - a.pos_turns) * k for a, h in zip(self.axes, self.config.home_lengths)]

    def status(self) -> dict[str, Any]:
        """Axis states, errors, heartbeat ages and CAN counters (plain types, for a Record)."""
        now = time.monotonic()
        with self._lock:
            c = self.counters
            return {
                "armed": self._armed,
                "fault": self._fault,
                "axes": [{"name": a.name, "node_id": a.node_id,
                          "state": None if a.state is None else P.state_name(a.state),
                          "error": a.error, "errors": P.error_names(a.error),
                          "heartbeat_age_s": None if a.last_heartbeat is None else round(now - a.last_heartbeat, 4),
                          "pos_turns": a.pos_turns, "vel_turns_s": a.vel_turns}
                         for a in self.axes],
                "can": {"tx": c.tx, "rx": c.rx, "malformed": c.malformed, "foreign": c.foreign,
                        "send_errors": c.send_errors, "malformed_kinds": dict(c.malformed_kinds)},
            }

    # ---------------------------------------------------------------- commands
    def arm(self, timeout: Optional[float] = None) -> None:
        """Clear errors, select torque/passthrough, enter closed loop; wait for heartbeats and a home reading."""
        self.check()
        timeout = self.config.arm_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        with self._lock:
            self._armed = self._homing = False
            since = {a.node_id: a.heartbeats for a in self.axes}
            for a in self.axes:
                a.home_turns = None
        confirmed: set[int] = set()
        last_request = -math.inf
        while True:
            # a controller that came up after the first request (booting, or it joined the bus
            # late) never saw it: ask again, as a host does, until the axis confirms closed loop
            if time.monotonic() - last_request >= REARM_PERIOD_S:
                for a in self.axes:
                    if a.node_id not in confirmed:
                        self._request_closed_loop(a.node_id)
                last_request = time.monotonic()
            with self._lock:
                for a in self.axes:
                    if (a.heartbeats > since[a.node_id] and a.state == AxisState.CLOSED_LOOP_CONTROL
                            and a.error == 0):
                        confirmed.add(a.node_id)
                if len(confirmed) == self.n and not self._homing:
                    self._homing = True  # the next encoder reading of each axis is its home
                if self._homing and all(a.home_turns is not None for a in self.axes):
                    self._armed = True
                    log.info("armed %s", ", ".join(a.label() for a in self.axes))
                    return
            if self._fault is not None:
                self.idle()
                raise ArmError(f"arming failed: {self._fault}")
            if time.monotonic() >= deadline:
                with self._lock:
                    why = "; ".join(f"{a.label()}: {a.describe()}" +
                                    ("" if a.node_id in confirmed else ", not in CLOSED_LOOP_CONTROL") +
                                    ("" if a.node_id not in confirmed or a.home_turns is not None else ", no encoder reading")
                                    for a in self.axes if a.node_id not in confirmed or a.home_turns is None)
                self.idle()
                raise ArmError(f"axes not armed within {timeout:g} s: {why}")
            # keep the watchdog of axes already in closed loop fed while the others come up
            for a in self.axes:
                self._send(P.encode(a.node_id, "Set_Input_Torque", Input_Torque=0.0))
            time.sleep(0.02)

    def _request_closed_loop(self, node_id: int) -> None:
        self._send(P.encode(node_id, "Clear_Errors", Identify=0))
        self._send(P.encode(node_id, "Set_Controller_Mode", Control_Mode=int(ControlMode.TORQUE_CONTROL),
                            Input_Mode=int(InputMode.PASSTHROUGH)))
        self._send(P.encode(node_id, "Set_Input_Torque", Input_Torque=0.0))
        self._send(P.encode(node_id, "Set_Axis_State", Axis_Requested_State=int(AxisState.CLOSED_LOOP_CONTROL)))

    def clamp(self, values: Sequence[float]) -> list[float]:
        """``values`` clamped to [torque_min, torque_max]; ValueError for a wrong count or NaN."""
        vals = list(values)
        if len(vals) != self.n:
            raise ValueError(f"expected {self.n} torques (one per axis), got {len(vals)}")
        out = []
        for i, v in enumerate(vals):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ValueError(f"torque for {self.axes[i].label()} is {v!r}, not a number")
            out.append(min(max(float(v), self.config.torque_min), self.config.torque_max))
        return out

    def send_torques(self, values: Sequence[float]) -> list[float]:
        """Send one torque per axis (clamped); returns the torques actually sent, N m."""
        sent = self.clamp(values)
        self.check()
        if not self._armed:
            raise DriverFault("send_torques before arm(): the axes are not in closed loop")
        for a, t in zip(self.axes, sent):
            self._send(P.encode(a.node_id, "Set_Input_Torque", Input_Torque=t))
        return sent

    def idle(self) -> None:
        """Zero torque, then IDLE on every axis; best effort, never raises."""
        self._armed = self._homing = False
        for a in self.axes:
            for name, sig in (("Set_Input_Torque", {"Input_Torque": 0.0}),
                              ("Set_Axis_State", {"Axis_Requested_State": int(AxisState.IDLE)})):
                try:
                    self._send(P.encode(a.node_id, name, **sig))
                except Exception as exc:  # noqa: BLE001 - idling must go on for the other axes
                    log.error("could not send %s to %s: %s", name, a.label(), exc)

    def wait_idle(self, timeout: float = 0.3) -> bool:
        """Wait until a heartbeat from every axis reports IDLE; False on timeout."""
        with self._lock:
            since = {a.node_id: a.heartbeats for a in self.axes}
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if all(a.heartbeats > since[a.node_id] and a.state == AxisState.IDLE for a in self.axes):
                    return True
            time.sleep(0.01)
        return False

    def estop(self) -> None:
        """Estop every axis (they latch ESTOP_REQUESTED until Clear_Errors); never raises."""
        self._armed = self._homing = False
        for a in self.axes:
            try:
                self._send(P.encode(a.node_id, "Estop"))
            except Exception as exc:  # noqa: BLE001
                log.error("could not send Estop to %s: %s", a.label(), exc)

    def close(self) -> None:
        """Stop the receiver and the monitor and flush the log (the bus stays open)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._notifier.stop(timeout=1.0)
        self._monitor.join(1.0)
        with self._log_lock:
            if self._writer is not None:
                self._writer.stop()
                self._writer = None

    # ---------------------------------------------------------------- internals
    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except Exception:
            with self._lock:
                self.counters.send_errors += 1
            raise
        with self._lock:
            self.counters.tx += 1
        if self._writer is not None:
            copy = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                               dlc=msg.dlc, data=msg.data, is_rx=False, channel=self._log_channel)
            self._log(copy)

    def _log(self, msg: can.Message) -> None:
        with self._log_lock:
            if self._writer is not None:
                self._writer.on_message_received(msg)

    def _on_frame(self, msg: can.Message) -> None:
        now = time.monotonic()
        if self._writer is not None:
            self._log(can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                  is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                  is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, dlc=msg.dlc,
                                  data=msg.data, is_rx=True, channel=self._log_channel, check=False))
        with self._lock:
            self.counters.rx += 1
            try:
                frame = P.decode(msg)
            except P.CanFrameError as exc:
                self.counters.malformed += 1
                self.counters.malformed_kinds[exc.kind] = self.counters.malformed_kinds.get(exc.kind, 0) + 1
                if exc.kind not in self._logged_kinds:
                    self._logged_kinds.add(exc.kind)
                    log.warning("ignoring a malformed frame: %s (further '%s' frames are counted)", exc, exc.kind)
                return
            a = self._by_node.get(frame.node_id)
            if a is None:
                self.counters.foreign += 1
                return
            if frame.request:
                return
            if frame.name == "Heartbeat":
                a.heartbeats += 1
                a.last_heartbeat = now
                a.state = int(frame.signals["Axis_State"])
                a.error = int(frame.signals["Axis_Error"])
                a.procedure_result = int(frame.signals["Procedure_Result"])
                if self._armed and (a.error or a.state != AxisState.CLOSED_LOOP_CONTROL):
                    reason = f"{a.label()} reports {a.describe()} while armed"
                else:
                    reason = None
            elif frame.name == "Get_Encoder_Estimates":
                a.pos_turns = float(frame.signals["Pos_Estimate"])
                a.vel_turns = float(frame.signals["Vel_Estimate"])
                a.last_encoder = now
                if self._homing and a.home_turns is None:
                    a.home_turns = a.pos_turns
                reason = None
            else:
                reason = None
        if reason is not None:
            self._set_fault(reason)

    def _on_bus_error(self, exc: Exception) -> None:
        # a failing bus fails again at once: stop receiving (from the receiver thread itself,
        # hence timeout=0: nothing to join) instead of spinning on the error
        notifier = getattr(self, "_notifier", None)
        if notifier is not None:
            notifier.stop(timeout=0)
        if not self._closed:
            self._set_fault(f"CAN bus error: {exc}")

    def _watch(self) -> None:
        # an axis that has not been heard from yet gets the arming time to appear (controllers
        # and host may come up together); once heard, heartbeat_timeout applies
        limit = self.config.heartbeat_timeout
        first = max(limit, self.config.arm_timeout)
        while not self._stop.wait(0.01):
            now = time.monotonic()
            with self._lock:
                late = [(a, now - (a.last_heartbeat if a.last_heartbeat is not None else self._started))
                        for a in self.axes]
            for a, age in late:
                if a.last_heartbeat is not None and age > limit:
                    self._set_fault(f"heartbeat lost: no heartbeat from {a.label()} for {age:.2f} s since the "
                                    f"last one (limit {limit:g} s)")
                    return
                if a.last_heartbeat is None and age > first:
                    self._set_fault(f"heartbeat lost: no heartbeat from {a.label()} in the {age:.2f} s since the "
                                    f"driver started")
                    return

    def _set_fault(self, reason: str) -> None:
        with self._lock:
            if self._fault is not None:
                return
            self._fault = reason
            self.fault_at = time.monotonic()
            was_armed = self._armed
        log.error("motor fault: %s", reason)
        if was_armed:
            self.idle()
