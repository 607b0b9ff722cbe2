"""The motor-controller side of the twin: ODrive axes speaking CANSimple (firmware 0.6.x) on a bus.

``ODriveDevice`` plays one single-axis ODrive (0.6.x boards are single-axis) per node id, all in
one thread on one python-can bus, driving a :class:`MotorPlant`. It behaves as the firmware does
where the host can tell:

* cyclic Heartbeat (``heartbeat_period``, 0.1 s) and Get_Encoder_Estimates (``encoder_period``,
  0.01 s) per axis; RTR / DLC-0 requests for Heartbeat, Get_Error, Get_Encoder_Estimates,
  Get_Iq and Get_Torques are answered on the same id;
* Set_Axis_State (IDLE, CLOSED_LOOP_CONTROL; other states are not modelled and are refused with
  Procedure_Result INVALID_STATE), Set_Controller_Mode, Set_Input_Torque (applied to the plant
  only in CLOSED_LOOP_CONTROL with TORQUE_CONTROL + PASSTHROUGH), Estop (ESTOP_REQUESTED, motor
  off, IDLE), Clear_Errors, Reboot (power-on defaults: IDLE, POSITION_CONTROL, no errors);
* the watchdog as ODrive implements it (``axis.cpp``): fed by every frame addressed to the
  axis and once on entering closed loop, checked only in closed loop; on expiry the motor gets
  0 torque, the axis goes IDLE and WATCHDOG_TIMER_EXPIRED stays latched until Clear_Errors;
  Set_Axis_State(CLOSED_LOOP_CONTROL) is refused while an error is latched.

Frames that are malformed (unknown cmd id, wrong length, NaN, out-of-range torque beyond
``torque_limit``, ...) are counted per kind, logged once per kind and ignored: never applied,
never a crash. Like the firmware, they still feed the watchdog: the host is alive.

One deliberate difference: the twin zeroes the torque setpoint whenever the axis disarms or
arms, so a stale setpoint is never applied on re-arming (the host driver sends 0 before arming
anyway, as it must on real hardware).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, replace
from typing import Any, Protocol, Sequence, runtime_checkable

from swim_hardware.odrive import protocol as P
from swim_hardware.odrive.protocol import AxisError, AxisState, ControlMode, InputMode, ProcedureResult

log = logging.getLogger("swim_twin.odrive_device")


@runtime_checkable
class MotorPlant(Protocol):
    """The physics behind the motor controllers (the twin plant implements it)."""

    def set_motor_torque(self, axis: int, torque: float) -> None:
        """Apply ``torque`` (N m) on motor ``axis`` until the next call."""

    def motor_state(self, axis: int) -> tuple[float, float]:
        """Motor ``axis`` now: (position in turns, velocity in turns/s)."""


@dataclass
class AxisStatus:
    """What one simulated ODrive axis holds (a copy is returned by ``ODriveDevice.status``)."""

    node_id: int
    axis: int  # index into the plant
    state: AxisState = AxisState.IDLE
    error: int = 0  # latched ODriveError bits (what the heartbeat reports)
    disarm_reason: int = 0
    procedure_result: ProcedureResult = ProcedureResult.SUCCESS
    control_mode: ControlMode = ControlMode.POSITION_CONTROL
    input_mode: InputMode = InputMode.PASSTHROUGH
    input_torque: float = 0.0  # last accepted setpoint, N m
    torque: float = 0.0  # what the plant is given now, N m
    last_feed: float | None = None  # monotonic time of the last watchdog feed
    watchdog_deadline: float | None = None
    disarmed_at: float | None = None  # monotonic time of the last disarm (idle, estop, watchdog)
    watchdog_expiries: int = 0
    frames_received: int = 0  # frames addressed to this axis


class ODriveDevice:
    """Simulated ODrive axes on ``bus`` for ``node_ids``, in a thread of their own."""

    def __init__(self, bus: Any, node_ids: Sequence[int], plant: MotorPlant, *, watchdog_timeout: float = 0.3,
                 heartbeat_period: float = 0.1, encoder_period: float = 0.01, torque_limit: float = 0.5,
                 enable_watchdog: bool = True, torque_constant: float = 0.05) -> None:
        """``torque_limit``: |Set_Input_Torque| above it is refused (N m); ``torque_constant``: N m/A for Get_Iq."""
        ids = list(node_ids)
        if not ids or len(set(ids)) != len(ids) or any(
                isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= P.MAX_NODE_ID for n in ids):
            raise ValueError(f"node_ids must be distinct ints in 0..{P.MAX_NODE_ID}, got {node_ids!r}")
        if not isinstance(plant, MotorPlant):
            raise TypeError(f"plant must implement MotorPlant (set_motor_torque, motor_state), got {type(plant).__name__}")
        for name, v in (("watchdog_timeout", watchdog_timeout), ("heartbeat_period", heartbeat_period),
                        ("encoder_period", encoder_period), ("torque_limit", torque_limit),
                        ("torque_constant", torque_constant)):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        self.bus = bus
        self.plant = plant
        self.watchdog_timeout = float(watchdog_timeout)
        self.heartbeat_period = float(heartbeat_period)
        self.encoder_period = float(encoder_period)
        self.torque_limit = float(torque_limit)
        self.enable_watchdog = bool(enable_watchdog)
        self.torque_constant = float(torque_constant)
        self._axes = {n: AxisStatus(node_id=n, axis=i) for i, n in enumerate(ids)}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.malformed: dict[str, int] = {}
        self.ignored: dict[str, int] = {}
        self.frames_received = 0
        self.frames_sent = 0
        self.send_errors = 0
        self.crashed: BaseException | None = None
        now = time.monotonic()
        self._next_hb = {n: now for n in ids}
        self._next_enc = {n: now for n in ids}

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> "ODriveDevice":
        if self._thread is not None:
            raise RuntimeError("ODriveDevice already started")
        for ax in self._axes.values():
            self._set_torque(ax, 0.0)
        self._thread = threading.Thread(target=self._run, name="odrive-device", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread (the controllers fall silent: no more heartbeats). Leaves the bus open."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> "ODriveDevice":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def status(self, node_id: int) -> AxisStatus:
        """A copy of one axis' state."""
        with self._lock:
            return replace(self._axes[node_id])

    def counters(self) -> dict[str, Any]:
        with self._lock:
            return {"received": self.frames_received, "sent": self.frames_sent, "send_errors": self.send_errors,
                    "malformed": dict(self.malformed), "ignored": dict(self.ignored)}

    # ---------------------------------------------------------------- the firmware loop
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                # the firmware takes every frame as it comes off the wire (an interrupt): frames
                # that queued up while this thread was not scheduled feed the watchdog at their
                # arrival time, before it is checked
                self._drain()
                now = time.monotonic()
                with self._lock:
                    self._check_watchdogs(now)
                    self._cyclic(now)
                    wake = self._next_wake()
                msg = self.bus.recv(timeout=max(0.0, min(wake - time.monotonic(), 0.05)))
                if msg is not None:
                    with self._lock:
                        self._handle(msg, self._arrival(msg))
        except Exception as exc:  # the bus went away (shut down) or a plant call failed
            if not self._stop.is_set():
                self.crashed = exc
                log.exception("ODrive device thread stopped: %s", exc)

    def _drain(self) -> None:
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            with self._lock:
                self._handle(msg, self._arrival(msg))

    @staticmethod
    def _arrival(msg: Any) -> float:
        """Monotonic time the frame reached this bus (its receive timestamp), never in the future."""
        now = time.monotonic()
        ts = getattr(msg, "timestamp", None)
        if not ts:
            return now
        age = time.time() - float(ts)
        return now - age if 0.0 <= age < 5.0 else now

    def _next_wake(self) -> float:
        times = list(self._next_hb.values()) + list(self._next_enc.values())
        times += [a.watchdog_deadline for a in self._axes.values() if a.watchdog_deadline is not None]
        return min(times)

    def _check_watchdogs(self, now: float) -> None:
        for ax in self._axes.values():
            if ax.watchdog_deadline is not None and now >= ax.watchdog_deadline:
                ax.watchdog_expiries += 1
                self._disarm(ax, AxisError.WATCHDOG_TIMER_EXPIRED, now)
                log.warning("node %d: watchdog expired (%.0f ms without a frame): motor off, IDLE",
                            ax.node_id, (now - (ax.last_feed or now)) * 1000)

    def _cyclic(self, now: float) -> None:
        for n, ax in self._axes.items():
            if now >= self._next_hb[n]:
                self._send(self._heartbeat(ax))
                self._next_hb[n] = max(self._next_hb[n] + self.heartbeat_period, now)
            if now >= self._next_enc[n]:
                try:
                    self._send(self._encoder(ax))
                except P.CanFrameError as exc:  # e.g. a plant that reports NaN
                    self._count(self.malformed, "internal", f"node {n}: no encoder frame: {exc}")
                self._next_enc[n] = max(self._next_enc[n] + self.encoder_period, now)

    # ---------------------------------------------------------------- frames in
    def _handle(self, msg: Any, now: float) -> None:
        self.frames_received += 1
        if msg.is_error_frame or msg.is_extended_id or msg.is_fd:
            node = None
        else:
            node = msg.arbitration_id >> P.CMD_BITS
            if node not in self._axes:
                return  # another device's traffic
            ax = self._axes[node]
            ax.frames_received += 1
            self._feed(ax, now)
        try:
            frame = P.decode(msg)
        except P.CanFrameError as exc:
            self._count(self.malformed, exc.kind, f"ignoring a malformed frame: {exc}")
            return
        ax = self._axes[frame.node_id]
        try:
            self._apply(ax, frame, now)
        except Exception as exc:  # a plant that raises must not take the controller down
            self._count(self.malformed, "internal", f"{frame.name} on node {ax.node_id} failed: {exc!r}")

    def _apply(self, ax: AxisStatus, f: P.Frame, now: float) -> None:
        name, s = f.name, f.signals
        if f.request:
            reply = {"Heartbeat": self._heartbeat, "Get_Encoder_Estimates": self._encoder,
                     "Get_Error": self._get_error, "Get_Iq": self._get_iq, "Get_Torques": self._get_torques}[name]
            self._send(reply(ax))
        elif name in ("Heartbeat", "Get_Encoder_Estimates", "Get_Error", "Get_Iq", "Get_Torques"):
            # a data frame of a message only an ODrive sends: someone else uses our node id
            self._count(self.ignored, "foreign-" + name, f"node {ax.node_id}: ignoring a {name} data frame")
        elif name == "Estop":
            self._disarm(ax, AxisError.ESTOP_REQUESTED, now)
        elif name == "Clear_Errors":
            ax.error = 0
            ax.procedure_result = ProcedureResult.SUCCESS
        elif name == "Reboot":
            self._reboot(ax, int(s["Action"]), now)
        elif name == "Set_Axis_State":
            self._request_state(ax, AxisState(s["Axis_Requested_State"]), now)
        elif name == "Set_Controller_Mode":
            ax.control_mode, ax.input_mode = ControlMode(s["Control_Mode"]), InputMode(s["Input_Mode"])
            self._set_torque(ax, self._effective_torque(ax))
        elif name == "Set_Input_Torque":
            t = float(s["Input_Torque"])
            if abs(t) > self.torque_limit:
                self._count(self.malformed, "out-of-range",
                            f"node {ax.node_id}: ignoring Input_Torque {t:.4g} N m beyond the limit {self.torque_limit:g}")
                return
            ax.input_torque = t
            self._set_torque(ax, self._effective_torque(ax))

    def _request_state(self, ax: AxisStatus, state: AxisState, now: float) -> None:
        if state is AxisState.IDLE:
            self._disarm(ax, AxisError.NONE, now)
            ax.procedure_result = ProcedureResult.SUCCESS
        elif state is AxisState.CLOSED_LOOP_CONTROL:
            if ax.error:
                ax.procedure_result = ProcedureResult.DISARMED
                self._count(self.ignored, "arm-with-error", f"node {ax.node_id}: closed loop refused, errors "
                            f"{'|'.join(P.error_names(ax.error))} are latched (send Clear_Errors first)")
                return
            if ax.state is not AxisState.CLOSED_LOOP_CONTROL:
                ax.input_torque = 0.0
            ax.state = AxisState.CLOSED_LOOP_CONTROL
            ax.procedure_result = ProcedureResult.SUCCESS
            self._feed(ax, now)
            self._set_torque(ax, self._effective_torque(ax))
        else:
            ax.procedure_result = ProcedureResult.INVALID_STATE
            self._count(self.ignored, "unsupported-state", f"node {ax.node_id}: state {state.name} is not modelled by the twin")

    def _reboot(self, ax: AxisStatus, action: int, now: float) -> None:
        if action != 0:
            self._count(self.ignored, f"reboot-action-{action}", f"node {ax.node_id}: Reboot action {action} "
                        "(configuration save/erase) has no effect on the twin")
            return
        self._disarm(ax, AxisError.NONE, now)
        ax.error = ax.disarm_reason = 0
        ax.procedure_result = ProcedureResult.SUCCESS
        ax.control_mode, ax.input_mode = ControlMode.POSITION_CONTROL, InputMode.PASSTHROUGH
        self._next_hb[ax.node_id] = self._next_enc[ax.node_id] = now

    # ---------------------------------------------------------------- state helpers
    def _feed(self, ax: AxisStatus, now: float) -> None:
        ax.last_feed = now
        if self.enable_watchdog and ax.state is AxisState.CLOSED_LOOP_CONTROL:
            ax.watchdog_deadline = now + self.watchdog_timeout

    def _disarm(self, ax: AxisStatus, error: int, now: float) -> None:
        if error:
            ax.error |= int(error)
            ax.disarm_reason = int(error)
            ax.procedure_result = ProcedureResult.DISARMED
        ax.state = AxisState.IDLE
        ax.watchdog_deadline = None
        ax.input_torque = 0.0
        ax.disarmed_at = now
        self._set_torque(ax, 0.0)

    def _effective_torque(self, ax: AxisStatus) -> float:
        if (ax.state is AxisState.CLOSED_LOOP_CONTROL and ax.control_mode is ControlMode.TORQUE_CONTROL
                and ax.input_mode is InputMode.PASSTHROUGH):
            return ax.input_torque
        return 0.0

    def _set_torque(self, ax: AxisStatus, torque: float) -> None:
        ax.torque = torque
        self.plant.set_motor_torque(ax.axis, torque)

    def _count(self, table: dict[str, int], kind: str, text: str) -> None:
        table[kind] = table.get(kind, 0) + 1
        if table[kind] == 1:
            log.warning("%s (further '%s' frames are counted, not logged)", text, kind)

    # ---------------------------------------------------------------- frames out
    def _heartbeat(self, ax: AxisStatus) -> Any:
        return P.encode(ax.node_id, "Heartbeat", Axis_Error=ax.error, Axis_State=int(ax.state),
                        Procedure_Result=int(ax.procedure_result), Trajectory_Done_Flag=1)

    def _encoder(self, ax: AxisStatus) -> Any:
        pos, vel = self.plant.motor_state(ax.axis)
        return P.encode(ax.node_id, "Get_Encoder_Estimates", Pos_Estimate=float(pos), Vel_Estimate=float(vel))

    def _get_error(self, ax: AxisStatus) -> Any:
        return P.encode(ax.node_id, "Get_Error", Active_Errors=ax.error, Disarm_Reason=ax.disarm_reason)

    def _get_iq(self, ax: AxisStatus) -> Any:
        iq = ax.torque / self.torque_constant
        return P.encode(ax.node_id, "Get_Iq", Iq_Setpoint=iq, Iq_Measured=iq)

    def _get_torques(self, ax: AxisStatus) -> Any:
        return P.encode(ax.node_id, "Get_Torques", Torque_Target=ax.input_torque, Torque_Estimate=ax.torque)

    def _send(self, msg: Any) -> None:
        try:
            self.bus.send(msg)
            self.frames_sent += 1
        except Exception as exc:
            if self._stop.is_set():
                raise
            self.send_errors += 1
            if self.send_errors == 1:
                log.warning("ODrive device: send failed (%s); further failures are counted", exc)
