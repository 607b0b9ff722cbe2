"""The twin's ODrive (firmware behaviour, watchdog, malformed frames) and the host TorqueDriver against it.

Everything runs on real swim_zenoh buses; the motors are :class:`Spool`, a small physical model.
"""

from __future__ import annotations

import math
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time

import can
import pytest

from swim_flow.transport import free_port
from swim_hardware.can_zenoh import ZenohCanBus
from swim_hardware.odrive import protocol as P
from swim_hardware.odrive.driver import ArmError, DriverConfig, DriverFault, TorqueDriver
from swim_hardware.odrive.protocol import AxisError, AxisState, ControlMode
from swim_twin.odrive_device import MotorPlant, ODriveDevice

pytestmark = pytest.mark.timeout(60)

WATCHDOG = 0.3


class Spool:
    """Motor rotor + tendon spool per axis: J dw/dt = tau - b w, integrated exactly between calls.

    J = 1e-4 kg m^2 and b = 0.02 N m s/rad (time constant 5 ms): 0.1 N m turns it at 5 rad/s.
    ``history`` holds every torque the controller applied: (monotonic time, axis, N m).
    """

    def __init__(self, n: int = 2, start_turns: tuple[float, ...] = (0.0, 0.0), inertia: float = 1e-4,
                 damping: float = 0.02) -> None:
        self.J, self.b = inertia, damping
        self._lock = threading.Lock()
        now = time.monotonic()
        self.theta = [2 * math.pi * t for t in start_turns[:n]]
        self.omega = [0.0] * n
        self.tau = [0.0] * n
        self.t = [now] * n
        self.history: list[tuple[float, int, float]] = []

    def _advance(self, i: int, now: float) -> None:
        dt, self.t[i] = now - self.t[i], now
        if dt <= 0:
            return
        k, w_inf = self.b / self.J, self.tau[i] / self.b
        decay = math.exp(-k * dt)
        self.theta[i] += w_inf * dt + (self.omega[i] - w_inf) * (1 - decay) / k
        self.omega[i] = w_inf + (self.omega[i] - w_inf) * decay

    def set_motor_torque(self, axis: int, torque: float) -> None:
        with self._lock:
            now = time.monotonic()
            self._advance(axis, now)
            self.tau[axis] = torque
            self.history.append((now, axis, torque))

    def motor_state(self, axis: int) -> tuple[float, float]:
        with self._lock:
            self._advance(axis, time.monotonic())
            return self.theta[axis] / (2 * math.pi), self.omega[axis] / (2 * math.pi)

    def torque(self, axis: int) -> float:
        with self._lock:
            return self.tau[axis]


def wait_until(pred, timeout: float, step: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


class Rig:
    """A device bus that listens, a plant, the device, and connecting buses for hosts."""

    def __init__(self, node_ids=(0, 1), start_turns=(0.0, 0.0), start: bool = True, **device_kw) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.dev_bus = ZenohCanBus(channel="twin", endpoint=self.endpoint, listen=True)
        self.plant = Spool(len(node_ids), start_turns)
        self.device = ODriveDevice(self.dev_bus, list(node_ids), self.plant, watchdog_timeout=WATCHDOG, **device_kw)
        if start:
            self.device.start()
        self.buses: list[ZenohCanBus] = []

    def bus(self) -> ZenohCanBus:
        b = ZenohCanBus(channel="twin", endpoint=self.endpoint)
        self.buses.append(b)
        return b

    def close(self) -> None:
        self.device.close()
        for b in self.buses + [self.dev_bus]:
            b.shutdown()


@pytest.fixture
def rig():
    r = Rig(start_turns=(3.25, -1.5))
    yield r
    r.close()


def send(bus: can.BusABC, node: int, name: str, **sig) -> None:
    bus.send(P.encode(node, name, **sig))


def arm_raw(bus: can.BusABC, node: int) -> None:
    send(bus, node, "Set_Controller_Mode", Control_Mode=1, Input_Mode=1)
    send(bus, node, "Set_Axis_State", Axis_Requested_State=8)


def test_the_plant_protocol_and_the_spool_model():
    s = Spool(1)
    assert isinstance(s, MotorPlant)
    s.set_motor_torque(0, 0.1)
    time.sleep(0.05)
    pos, vel = s.motor_state(0)
    assert vel == pytest.approx(0.1 / 0.02 / (2 * math.pi), rel=1e-3)  # terminal speed after 10 time constants
    assert pos == pytest.approx(vel * (time.monotonic() - s.history[0][0]), rel=0.2)
    with pytest.raises(TypeError, match="MotorPlant"):
        ODriveDevice(None, [0], object())
    with pytest.raises(ValueError, match="node_ids"):
        ODriveDevice(None, [0, 0], s)


def test_cyclic_frames_and_answers_to_requests(rig):
    host = rig.bus()
    time.sleep(0.1)
    while host.recv(0) is not None:  # what queued up before the window
        pass
    counts: dict[tuple[int, str], int] = {}
    t_start = time.time()
    while time.time() < t_start + 0.6:
        m = host.recv(0.05)
        if m is not None and m.timestamp <= t_start + 0.5:  # stamped on reception
            f = P.decode(m)
            counts[f.node_id, f.name] = counts.get((f.node_id, f.name), 0) + 1
    for node in (0, 1):
        assert 3 <= counts.get((node, "Heartbeat"), 0) <= 7, counts  # 100 ms period
        assert 20 <= counts.get((node, "Get_Encoder_Estimates"), 0) <= 55, counts  # 10 ms period
    for name in ("Get_Error", "Get_Iq", "Get_Torques", "Heartbeat"):
        host.send(P.encode(1, name))
        got = _wait_frame(host, 1, name)
        assert got is not None and not got.request, name
    host.send(can.Message(arbitration_id=1 << 5 | 0x09, data=b"", is_extended_id=False))  # DLC-0 request
    enc = _wait_frame(host, 1, "Get_Encoder_Estimates")
    assert enc.signals["Pos_Estimate"] == pytest.approx(-1.5)
    hb = _wait_frame(host, 0, "Heartbeat")
    assert hb.signals["Axis_State"] == AxisState.IDLE and hb.signals["Axis_Error"] == 0


def _wait_frame(bus: can.BusABC, node: int, name: str, timeout: float = 1.0) -> P.Frame | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = bus.recv(0.05)
        if m is None:
            continue
        f = P.decode(m)
        if f.node_id == node and f.name == name:
            return f
    return None


def test_torque_is_applied_only_in_closed_loop_torque_passthrough(rig):
    host = rig.bus()
    time.sleep(0.05)
    send(host, 0, "Set_Input_Torque", Input_Torque=0.1)  # IDLE: stored, not applied
    send(host, 0, "Set_Axis_State", Axis_Requested_State=8)  # closed loop, but POSITION_CONTROL (power-on)
    send(host, 0, "Set_Input_Torque", Input_Torque=0.1)
    # all three frames handled (the first one already stores 0.1, so wait for the state too)
    assert wait_until(lambda: rig.device.status(0).input_torque == pytest.approx(0.1)
                      and rig.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL, 1.0)
    st = rig.device.status(0)
    assert st.state is AxisState.CLOSED_LOOP_CONTROL and st.control_mode is ControlMode.POSITION_CONTROL
    assert rig.plant.torque(0) == 0.0
    send(host, 0, "Set_Controller_Mode", Control_Mode=1, Input_Mode=6)  # TORQUE_RAMP is not modelled: 0
    send(host, 0, "Set_Input_Torque", Input_Torque=0.1)
    time.sleep(0.05)
    assert rig.plant.torque(0) == 0.0
    send(host, 0, "Set_Controller_Mode", Control_Mode=1, Input_Mode=1)
    assert wait_until(lambda: rig.plant.torque(0) == pytest.approx(0.1), 1.0)
    assert rig.plant.torque(1) == 0.0  # the other axis is untouched
    send(host, 0, "Set_Axis_State", Axis_Requested_State=1)
    assert wait_until(lambda: rig.plant.torque(0) == 0.0 and rig.device.status(0).state is AxisState.IDLE, 1.0)
    assert rig.device.status(0).error == 0
    send(host, 0, "Set_Axis_State", Axis_Requested_State=3)  # calibration is not modelled by the twin
    assert wait_until(lambda: rig.device.status(0).procedure_result == P.ProcedureResult.INVALID_STATE, 1.0)
    assert rig.device.status(0).state is AxisState.IDLE


def test_malformed_frames_are_counted_logged_once_and_never_applied(rig, caplog):
    host = rig.bus()
    time.sleep(0.05)
    arm_raw(host, 0)
    send(host, 0, "Set_Input_Torque", Input_Torque=0.05)
    assert wait_until(lambda: rig.plant.torque(0) == pytest.approx(0.05), 1.0)
    bad = {
        "unknown-id": can.Message(arbitration_id=0x00C, data=bytes(8), is_extended_id=False),
        "wrong-length": can.Message(arbitration_id=0x00E, data=struct.pack("<f", 0.1)[:2], is_extended_id=False),
        "bad-value": can.Message(arbitration_id=0x00E, data=struct.pack("<f", math.nan) + bytes(4), is_extended_id=False),
        "out-of-range": P.encode(0, "Set_Input_Torque", Input_Torque=0.9),  # limit 0.5 N m
        "bad-rtr": can.Message(arbitration_id=0x00E, is_remote_frame=True, dlc=8, is_extended_id=False),
        "extended-id": can.Message(arbitration_id=0x00E, data=bytes(8), is_extended_id=True),
    }
    inf = can.Message(arbitration_id=0x00E, data=struct.pack("<f", -math.inf) + bytes(4), is_extended_id=False)
    with caplog.at_level("WARNING", logger="swim_twin.odrive_device"):
        for _ in range(3):
            for m in bad.values():
                host.send(m)
        host.send(inf)
        host.send(can.Message(arbitration_id=5 << 5 | 0x0E, data=bytes(8), is_extended_id=False))  # node 5: not ours
        send(host, 0, "Get_Error")  # a marker: once answered, every frame before it was handled
        assert _wait_frame(host, 0, "Get_Error") is not None
    c = rig.device.counters()
    assert c["malformed"] == {"unknown-id": 3, "wrong-length": 3, "bad-value": 4, "out-of-range": 3, "bad-rtr": 3,
                              "extended-id": 3}
    assert rig.device.running and rig.device.crashed is None
    st = rig.device.status(0)
    assert st.state is AxisState.CLOSED_LOOP_CONTROL and st.error == 0  # malformed frames do not disarm
    assert rig.plant.torque(0) == pytest.approx(0.05) and st.input_torque == pytest.approx(0.05)
    assert all(t == pytest.approx(0.05) or t == 0.0 for _, a, t in rig.plant.history if a == 0)
    for kind in bad:
        logged = [r for r in caplog.records if f"'{kind}'" in r.getMessage()]
        assert len(logged) == 1, (kind, [r.getMessage() for r in caplog.records])
    send(host, 0, "Set_Axis_State", Axis_Requested_State=1)


HOST = textwrap.dedent("""
    import sys, time, can
    from swim_hardware.odrive.driver import DriverConfig, TorqueDriver
    bus = can.Bus(interface="swim_zenoh", channel="twin", endpoint=sys.argv[1])
    drv = TorqueDriver(bus, DriverConfig(node_ids=(0, 1)))
    drv.arm()
    print("armed", flush=True)
    while True:
        drv.send_torques([0.05, 0.08])
        time.sleep(0.1)
""")


def test_watchdog_trips_when_the_host_process_is_killed_and_stays_latched(rig):
    proc = subprocess.Popen([sys.executable, "-c", HOST, rig.endpoint], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "armed", proc.stderr.read() if proc.poll() is not None else ""
        assert wait_until(lambda: rig.plant.torque(1) == pytest.approx(0.08), 2.0)
        time.sleep(0.35)  # longer than the watchdog: the 10 Hz stream keeps it fed
        assert rig.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(5)
    finally:
        proc.kill()
    assert wait_until(lambda: all(rig.device.status(n).state is AxisState.IDLE for n in (0, 1)), 2.0)
    for n in (0, 1):
        st = rig.device.status(n)
        reaction = st.disarmed_at - st.last_feed
        print(f"node {n}: watchdog reaction {reaction * 1000:.1f} ms after the last frame, "
              f"{(st.disarmed_at - killed) * 1000:.0f} ms after SIGKILL")
        assert WATCHDOG <= reaction <= WATCHDOG + 0.05
        # the last frame came at most one 10 Hz period before the kill
        assert WATCHDOG - 0.1 - 0.05 <= st.disarmed_at - killed <= WATCHDOG + 0.05
        assert st.error == AxisError.WATCHDOG_TIMER_EXPIRED and st.watchdog_expiries == 1
        assert st.torque == 0.0 and rig.plant.torque(n) == 0.0
        assert [h for h in rig.plant.history if h[1] == n][-1][2] == 0.0

    host = rig.bus()
    time.sleep(0.05)
    arm_raw(host, 0)  # latched: closed loop is refused until Clear_Errors
    hb = _wait_frame(host, 0, "Heartbeat")
    time.sleep(0.15)
    hb = _wait_frame(host, 0, "Heartbeat")
    assert hb.signals["Axis_State"] == AxisState.IDLE and hb.signals["Axis_Error"] == AxisError.WATCHDOG_TIMER_EXPIRED
    assert hb.signals["Procedure_Result"] == P.ProcedureResult.DISARMED
    send(host, 0, "Clear_Errors", Identify=0)
    arm_raw(host, 0)
    assert wait_until(lambda: rig.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL, 1.0)
    assert rig.device.status(0).error == 0
    # nobody feeds it now: it trips again, 0.3 s after entering closed loop
    assert wait_until(lambda: rig.device.status(0).state is AxisState.IDLE, 1.0)
    assert rig.device.status(0).watchdog_expiries == 2


def test_estop_latches_until_clear_errors_and_reboot_restores_defaults(rig):
    host = rig.bus()
    time.sleep(0.05)
    arm_raw(host, 1)
    send(host, 1, "Set_Input_Torque", Input_Torque=0.02)
    assert wait_until(lambda: rig.plant.torque(1) == pytest.approx(0.02), 1.0)
    send(host, 1, "Estop")
    assert wait_until(lambda: rig.device.status(1).state is AxisState.IDLE, 1.0)
    assert rig.device.status(1).error == AxisError.ESTOP_REQUESTED and rig.plant.torque(1) == 0.0
    arm_raw(host, 1)
    send(host, 1, "Get_Error")
    err = _wait_frame(host, 1, "Get_Error")
    assert err.signals == {"Active_Errors": AxisError.ESTOP_REQUESTED, "Disarm_Reason": AxisError.ESTOP_REQUESTED}
    assert rig.device.status(1).state is AxisState.IDLE
    send(host, 1, "Reboot", Action=0)
    send(host, 1, "Get_Error")
    assert _wait_frame(host, 1, "Get_Error").signals["Active_Errors"] == 0
    st = rig.device.status(1)
    assert st.control_mode is ControlMode.POSITION_CONTROL and st.state is AxisState.IDLE


def driver_for(rig: Rig, **cfg) -> TorqueDriver:
    kw = dict(node_ids=(0, 1), home_lengths=(0.20, 0.22), spool_radius=0.008, torque_min=0.0, torque_max=0.15)
    kw.update(cfg)
    return TorqueDriver(rig.bus(), DriverConfig(**kw))


def test_driver_arms_clamps_and_tracks_tendon_lengths(rig, tmp_path):
    drv = TorqueDriver(rig.bus(), DriverConfig(home_lengths=(0.20, 0.22)), log_path=tmp_path / "can.log")
    try:
        t0 = time.monotonic()
        drv.arm()
        print(f"armed in {(time.monotonic() - t0) * 1000:.0f} ms")
        for n in (0, 1):
            st = rig.device.status(n)
            assert st.state is AxisState.CLOSED_LOOP_CONTROL and st.control_mode is ControlMode.TORQUE_CONTROL
        assert drv.tendon_lengths() == pytest.approx([0.20, 0.22], abs=1e-9)  # home = the reset pose
        home = [a.home_turns for a in drv.axes]
        assert home == pytest.approx([3.25, -1.5], abs=1e-6)
        assert drv.send_torques([0.5, -0.2]) == [0.15, 0.0]
        assert wait_until(lambda: rig.plant.torque(0) == pytest.approx(0.15), 1.0)
        assert rig.plant.torque(1) == 0.0
        tx = drv.counters.tx
        for bad, why in (([math.nan, 0.1], "not a number"), ([0.1], "expected 2 torques"), ([0.1, "x"], "not a number")):
            with pytest.raises(ValueError, match=why):
                drv.send_torques(bad)
        assert drv.counters.tx == tx  # nothing was sent
        for _ in range(3):
            drv.send_torques([0.1, 0.05])
            time.sleep(0.1)
        drv.send_torques([0.0, 0.0])
        time.sleep(0.1)  # the spool stops within ms (5 ms time constant); encoder frames every 10 ms
        drv.send_torques([0.0, 0.0])
        lengths = drv.tendon_lengths()
        pos = [rig.plant.motor_state(i)[0] for i in (0, 1)]
        expected = [h + (t0_ - p) * 2 * math.pi * 0.008 for h, t0_, p in zip((0.20, 0.22), home, pos)]
        assert lengths == pytest.approx(expected, abs=1e-5)
        assert lengths[0] < 0.20 - 0.005 and lengths[1] < 0.22 - 0.001  # pulling winds the tendon in
        st = drv.status()
        assert st["armed"] and st["fault"] is None and [a["state"] for a in st["axes"]] == ["CLOSED_LOOP_CONTROL"] * 2
        assert all(0 <= a["heartbeat_age_s"] <= 0.2 for a in st["axes"])
        drv.idle()
        assert drv.wait_idle(0.5)
        assert all(rig.device.status(n).state is AxisState.IDLE and rig.device.status(n).error == 0 for n in (0, 1))
        with pytest.raises(DriverFault, match="before arm"):
            drv.send_torques([0.1, 0.1])
    finally:
        drv.close()
    counters = drv.counters
    frames = list(can.LogReader(str(tmp_path / "can.log")))
    assert len(frames) == counters.tx + counters.rx
    assert sum(not f.is_rx for f in frames) == counters.tx and counters.malformed == 0
    assert all(f.channel == "can0" for f in frames)


def test_driver_faults_within_the_heartbeat_timeout_when_the_device_falls_silent(rig):
    drv = driver_for(rig)
    try:
        drv.arm()
        drv.send_torques([0.05, 0.05])
        time.sleep(0.05)
        rig.device.close()  # the controllers stop talking (power or CAN lost)
        stopped = time.monotonic()
        # the axis heard from longest ago goes late first: the fault is timed from its heartbeat
        # (timing it from the other axis's, up to one heartbeat period later, made this flaky)
        last = min(a.last_heartbeat for a in drv.axes)
        assert wait_until(lambda: drv.fault is not None, 2.0)
        faulted = drv.fault_at
        print(f"fault {faulted - stopped:.4f} s after the device stopped, {faulted - last:.4f} s after the "
              f"oldest last heartbeat")
        assert "heartbeat lost" in drv.fault and "motor (node" in drv.fault
        # 0.5 s after the last heartbeat; the margin is for a loaded machine (typically 5-15 ms)
        assert 0.5 <= faulted - last <= 0.5 + 0.08 and faulted - stopped <= 0.5 + 0.08
        with pytest.raises(DriverFault, match="heartbeat lost"):
            drv.send_torques([0.05, 0.05])
    finally:
        drv.close()


def test_an_axis_error_while_armed_is_a_fault_and_idles_every_axis(rig):
    drv = driver_for(rig)
    other = rig.bus()
    try:
        drv.arm()
        drv.send_torques([0.05, 0.07])
        assert wait_until(lambda: rig.plant.torque(1) == pytest.approx(0.07), 1.0)
        send(other, 1, "Estop")  # someone else on the bus estops the right motor
        assert wait_until(lambda: drv.fault is not None, 1.0)
        assert "right motor (node 1)" in drv.fault and "ESTOP_REQUESTED" in drv.fault
        assert wait_until(lambda: rig.device.status(0).state is AxisState.IDLE, 1.0)  # the driver idled the others
        assert rig.device.status(0).error == 0 and rig.plant.torque(0) == 0.0
    finally:
        drv.close()


def test_arming_names_the_axis_that_does_not_come_up():
    rig = Rig(node_ids=(0,))  # only the left controller is on the bus
    try:
        drv = driver_for(rig, arm_timeout=0.6)
        with pytest.raises(ArmError, match=r"right motor \(node 1\)") as info:
            drv.arm()
        assert "no heartbeat" in str(info.value)
        assert wait_until(lambda: rig.device.status(0).state is AxisState.IDLE, 1.0)  # left idled again
        drv.close()
        drv = driver_for(rig, node_ids=(0,), home_lengths=(0.2,), names=("left",), arm_timeout=0.3)
        drv.bus.send(P.encode(0, "Estop"))
        drv.arm()  # Clear_Errors first: a latched error from before does not block arming
        drv.idle()
        drv.close()
        with pytest.raises(ValueError, match="home_lengths has 1 entries for 2 node_ids"):
            DriverConfig(node_ids=(0, 1), home_lengths=(0.2,))
        with pytest.raises(ValueError, match="torque_min"):
            DriverConfig(torque_min=0.2, torque_max=0.1)
    finally:
        rig.close()


def test_arming_waits_for_controllers_that_come_up_late():
    """The plant may come up seconds after the host: the twin starts with its dataflow (3.2 s on a
    loaded machine, where the old 2 s default failed the README's main command) and a rig's
    controllers boot. The default arming time covers that; nothing is driven before arming."""
    rig = Rig(start=False)
    drv = driver_for(rig)  # the default arm_timeout
    late = threading.Timer(3.5, rig.device.start)
    try:
        late.start()
        t0 = time.monotonic()
        drv.arm()
        assert time.monotonic() - t0 >= 3.4
        assert all(rig.device.status(n).state is AxisState.CLOSED_LOOP_CONTROL for n in (0, 1))
        assert drv.fault is None
    finally:
        late.cancel()
        drv.close()
        rig.close()


def test_idle_never_raises_even_without_a_bus(rig):
    drv = driver_for(rig)
    drv.arm()
    drv.bus.shutdown()
    drv.idle()  # logs, does not raise
    drv.estop()
    drv.close()
