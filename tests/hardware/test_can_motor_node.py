"""The can_motor node in real dataflow runs (the swim-flow CLI) against an ODriveDevice in this process.

The device's bus listens on a free port that the run's motors node connects to
(``--set motors.endpoint=...``); the motors are :class:`Spool` models, whose torque history shows
exactly what the controllers applied and when.
"""

from __future__ import annotations

import json
import math
import re
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from swim_flow.transport import free_port
from swim_hardware.can_zenoh import ZenohCanBus
from swim_hardware.odrive.protocol import AxisState
from swim_twin.odrive_device import ODriveDevice
from test_odrive_device import Spool, wait_until

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "twin"))
from twin_helpers import node_pid  # noqa: E402

pytestmark = pytest.mark.timeout(90)

ROOT = Path(__file__).resolve().parents[2]
SWIM_FLOW = Path(sys.executable).with_name("swim-flow")
START_TURNS = (2.0, -0.5)
HOME = (0.20, 0.22)
RADIUS = 0.008

SOURCE = '''
"""Test source: sends `rows` as one commands message (again every `period_s` if > 0)."""
from dataclasses import dataclass
from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array


@dataclass
class Params:
    rows: list[list[float]] = param(default_factory=list, help="(N, 2) torques")
    kind: str = param("command_sequence", "kind tag")
    period_s: float = param(0.0, "resend period, 0 = once")
    bad_first: bool = param(False, "first send three malformed messages")
    crash_after_s: float = param(0.0, "raise this long after sending (0 = never)")


SPEC = NodeSpec(description="test commands source", params=Params, outputs={"commands": Port("", (Array,))})


def run(node, params):
    import numpy as np
    if params.bad_first:
        node.send_output("commands", Array(np.full((3, 3), 0.111), kind=params.kind))
        node.send_output("commands", Array(np.array([[0.111, float("nan")]]), kind=params.kind))
        node.send_output("commands", Array(np.full((2, 2), 0.111), kind="torques"))
    while True:
        node.send_output("commands", Array(np.array(params.rows), names=["left", "right"], units="N m",
                                           kind=params.kind))
        if params.crash_after_s:
            node.next(timeout=params.crash_after_s)
            raise RuntimeError("commands source crashed (on purpose)")
        if not params.period_s:
            return
        node.next(timeout=params.period_s)
        if node.stop_requested:
            return
'''

SINK = '''
"""Test sink: appends every message it gets as a JSON line to `path`."""
import json
from dataclasses import dataclass
from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    path: str = param("", "JSON lines file")


SPEC = NodeSpec(description="test sink", params=Params, dynamic_inputs=True)


def run(node, params):
    with open(params.path, "a") as f:
        for ev in node:
            if ev.type != "INPUT":
                continue
            v = ev.value
            rec = {"port": ev.id}
            if hasattr(v, "text"):
                rec["text"] = v.text
            elif isinstance(getattr(v, "data", None), dict):
                rec["data"] = v.data
            else:
                rec["data"], rec["names"] = v.data.tolist(), v.names
            f.write(json.dumps(rec) + "\\n")
            f.flush()
'''


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


class Twin:
    """The motor side of the twin: a listening swim_zenoh bus, two spools, the ODrive device."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.bus = ZenohCanBus(channel="twin", endpoint=self.endpoint, listen=True)
        self.plant = Spool(2, START_TURNS)
        self.device = ODriveDevice(self.bus, [0, 1], self.plant, watchdog_timeout=0.3, torque_limit=0.5).start()

    def values(self, axis: int) -> list[tuple[float, float]]:
        return [(t, v) for t, a, v in list(self.plant.history) if a == axis]

    def assert_idle_and_safe(self) -> None:
        for n in (0, 1):
            st = self.device.status(n)
            assert st.state is AxisState.IDLE, f"node {n} left in {st.state.name}"
            assert st.error == 0 and st.watchdog_expiries == 0, f"node {n}: idled by the watchdog, not the node"
            assert st.torque == 0.0 and self.plant.torque(n) == 0.0

    def close(self) -> None:
        self.device.close()
        self.bus.shutdown()


@pytest.fixture
def twin():
    t = Twin()
    yield t
    t.close()


def write_flow(tmp_path: Path, seq_params: str, motors_params: str, sink: bool = True) -> Path:
    (tmp_path / "seq_source.py").write_text(SOURCE)
    (tmp_path / "sink.py").write_text(SINK)
    text = f"""
    name: can-motor-test
    nodes:
      - id: seq
        node: {tmp_path}/seq_source.py
        params: {seq_params}
      - id: motors
        node: can_motor
        params: {motors_params}
        inputs:
          tick: timer/hz/10
          commands: seq/commands
        finishes_run: true
    """
    if sink:
        text += f"""
      - id: sink
        node: {tmp_path}/sink.py
        params: {{path: "{tmp_path}/sink.jsonl"}}
        inputs: {{tendons: motors/tendons, executed: motors/executed, state: motors/state, done: motors/done}}
    """
    p = tmp_path / "flow.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def motors_params(tmp_path: Path, **extra) -> str:
    d = {"home_lengths": list(HOME), "spool_radius": RADIUS, "torque_max": 0.15,
         "can_log": f"{tmp_path}/{{run_id}}-{{node}}-can.log", **extra}
    return json.dumps(d)


def launch(flow: Path, twin: Twin, run_id: str) -> subprocess.Popen:
    return subprocess.Popen([str(SWIM_FLOW), "run", str(flow), "--no-record", "--run-id", run_id,
                             "--set", f"motors.endpoint={twin.endpoint}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class Output:
    """Collects a process's output lines in a thread (so that its pipe never fills)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._t = threading.Thread(target=lambda: self.lines.extend(iter(proc.stdout.readline, "")), daemon=True)
        self._t.start()

    def text(self) -> str:
        self._t.join(5)
        return "".join(self.lines)


def check_can_log(tmp_path: Path, run_id: str, out: str, twin: Twin) -> None:
    m = re.search(r"CAN traffic: tx (\d+) rx (\d+) malformed (\d+)", out)
    assert m, out
    tx, rx, malformed = map(int, m.groups())
    frames = list(can.LogReader(str(tmp_path / f"{run_id}-motors-can.log")))
    assert len(frames) == tx + rx and sum(not f.is_rx for f in frames) == tx and malformed == 0
    assert twin.device.counters()["received"] == tx  # every frame the host sent reached the controllers


def _chunk_ends(values: list[tuple[float, float]]) -> int:
    """How often a chunk's 8th row (0.08) was followed by the next chunk's first row (0.01)."""
    n, seen_end = 0, False
    for _, v in values:
        if v == f32(0.08):
            seen_end = True
        elif v == f32(0.01) and seen_end:
            n, seen_end = n + 1, False
    return n


def first_times(values: list[tuple[float, float]], wanted: list[float]) -> list[float]:
    """The time each wanted value was first applied, in order (each after the previous)."""
    times, i = [], 0
    for t, v in values:
        if i < len(wanted) and v == f32(wanted[i]):
            times.append(t)
            i += 1
    assert i == len(wanted), f"applied {[v for _, v in values]}, expected {wanted} in this order"
    return times


def test_a_sequence_is_played_at_10_hz_clamped_and_the_motors_end_idle(twin, tmp_path):
    rows = [[0.05, 0.10], [0.20, 0.02], [-0.05, 0.12], [0.08, 0.30], [0.03, 0.04]]
    sent = [[0.05, 0.10], [0.15, 0.02], [0.0, 0.12], [0.08, 0.15], [0.03, 0.04]]  # clamped to [0, 0.15]
    run_id = f"t-{uuid.uuid4().hex[:10]}"
    flow = write_flow(tmp_path, json.dumps({"rows": rows, "bad_first": True}),
                      motors_params(tmp_path, finish_when_done=True, settle_s=0.3))
    proc = launch(flow, twin, run_id)
    out = Output(proc)
    rc = proc.wait(60)
    text = out.text()
    print(text)
    assert rc == 0, text
    twin.assert_idle_and_safe()

    for axis in (0, 1):
        values = twin.values(axis)
        col = [r[axis] for r in sent]
        times = first_times(values, col + [0.0])
        gaps = [b - a for a, b in zip(times, times[1:len(col)])]
        assert all(0.05 <= g <= 0.15 for g in gaps), f"axis {axis}: rows applied {gaps} s apart (10 Hz)"
        assert times[len(col) - 1] - times[0] == pytest.approx(0.1 * (len(col) - 1), abs=0.08)
        played = [v for t, v in values if times[0] <= t < times[len(col) - 1]]
        assert played == [f32(v) for v in col[:-1]], f"axis {axis}: each row is sent on exactly one tick"
        assert times[-1] - times[len(col) - 1] >= 0.25  # the last row is held while settling (0.3 s)
        assert f32(0.111) not in [v for _, v in values]  # malformed messages were never applied

    assert "refusing commands message (not applied): shape (3, 3), expected (N, 2)" in text
    assert "row 0 column 1 is nan" in text and "kind 'torques' is not one of" in text
    assert "motors idle (confirmed by heartbeats)" in text

    recs = [json.loads(line) for line in (tmp_path / "sink.jsonl").read_text().splitlines()]
    executed = [r["data"] for r in recs if r["port"] == "executed"]
    i = next(k for k, e in enumerate(executed) if e != [0.0, 0.0])
    assert all(e == [0.0, 0.0] for e in executed[:i])  # before the sequence arrived (hold of nothing)
    assert executed[i:i + 4] == [pytest.approx(r) for r in sent[:4]]
    assert all(e == pytest.approx(sent[4]) for e in executed[i + 4:]) and len(executed) - i >= 6, executed
    tendons = [r for r in recs if r["port"] == "tendons"]
    assert len(tendons) >= len(executed) - 1 and tendons[0]["names"] == ["left", "right"]
    assert tendons[0]["data"] == pytest.approx(list(HOME), abs=2e-4)  # armed at the reset pose
    end = [twin.plant.motor_state(a)[0] for a in (0, 1)]
    expected = [h + (s - p) * 2 * math.pi * RADIUS for h, s, p in zip(HOME, START_TURNS, end)]
    assert tendons[-1]["data"] == pytest.approx(expected, abs=3e-3)
    assert all(e < h - 0.01 for e, h in zip(expected, HOME))  # the tendons were wound in by > 1 cm
    done = [r["text"] for r in recs if r["port"] == "done"]
    assert len(done) == 1 and done[0].startswith("played a command_sequence to its end: 5 commands in "), done
    states = [r["data"] for r in recs if r["port"] == "state"]
    assert states and states[0]["axes"][0]["state"] == "CLOSED_LOOP_CONTROL" and states[0]["fault"] is None
    check_can_log(tmp_path, run_id, text, twin)


def test_ctrl_c_leaves_the_motors_at_zero_torque_and_idle(twin, tmp_path):
    chunk = [[0.01 * (k + 1), 0.005 * (k + 1)] for k in range(15)]
    run_id = f"t-{uuid.uuid4().hex[:10]}"
    flow = write_flow(tmp_path, json.dumps({"rows": chunk, "kind": "command_chunk", "period_s": 1.2}),
                      motors_params(tmp_path, play=8), sink=False)
    proc = launch(flow, twin, run_id)
    out = Output(proc)
    try:
        # the second chunk played to its 8th row, then the third chunk's first row
        assert wait_until(lambda: _chunk_ends(twin.values(0)) >= 2, 20.0, 0.02), "".join(out.lines)
        assert twin.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(20)
    finally:
        proc.kill()
    text = out.text()
    print(text)
    assert rc == 0, text
    twin.assert_idle_and_safe()
    values = [v for _, v in twin.values(0)]
    assert max(values) == f32(0.08), "play=8: rows 9..15 of a chunk are never played"
    i = values.index(f32(0.08), values.index(f32(0.01), values.index(f32(0.08)) + 1))  # second chunk's last row
    j = values.index(f32(0.01), i)
    # held (on_empty=hold) until the next chunk: 1.2 s period - 8 rows of 0.1 s = ~4 ticks
    assert j - i >= 2 and set(values[i:j]) == {f32(0.08)}, values
    assert values[i - 7:i + 1] == [f32(0.01 * (k + 1)) for k in range(8)]  # rows 1..8, one tick each
    assert "motors idle (confirmed by heartbeats)" in text
    check_can_log(tmp_path, run_id, text, twin)


def test_a_lost_heartbeat_stops_the_run_with_a_clear_error(twin, tmp_path):
    rows = [[0.02, 0.02]] * 100
    run_id = f"t-{uuid.uuid4().hex[:10]}"
    flow = write_flow(tmp_path, json.dumps({"rows": rows}), motors_params(tmp_path, can_log=""), sink=False)
    proc = launch(flow, twin, run_id)
    out = Output(proc)
    try:
        assert wait_until(lambda: twin.plant.torque(0) == f32(0.02), 20.0, 0.02), "".join(out.lines)
        twin.device.close()  # the controllers fall silent
        silenced = time.monotonic()
        rc = proc.wait(20)
        ended = time.monotonic()
    finally:
        proc.kill()
    text = out.text()
    print(text)
    assert rc == 1, text
    m = re.search(r"heartbeat lost: no heartbeat from (left|right) motor \(node [01]\) for ([0-9.]+) s", text)
    assert m, text
    assert float(m.group(2)) <= 0.5 + 0.05
    assert "ERROR: node 'motors' exited with code" in text or "node 'motors' failed" in text, text
    assert ended - silenced < 6.0


def _node_pid(run_id: str, node_id: str) -> int | None:
    return node_pid(run_id, node_id)


@pytest.mark.parametrize("how", ["sigterm-to-node", "sigterm-burst-to-node", "source-crash"])
def test_sigterm_or_a_failed_commands_source_also_leave_the_motors_idle(twin, tmp_path, how):
    rows = [[0.04, 0.06]] * 100
    run_id = f"t-{uuid.uuid4().hex[:10]}"
    seq = {"rows": rows, "crash_after_s": 1.0 if how == "source-crash" else 0.0}
    flow = write_flow(tmp_path, json.dumps(seq), motors_params(tmp_path, can_log=""), sink=False)
    proc = launch(flow, twin, run_id)
    out = Output(proc)
    try:
        assert wait_until(lambda: twin.plant.torque(1) == f32(0.06), 20.0, 0.02), "".join(out.lines)
        if how.startswith("sigterm"):
            pid = _node_pid(run_id, "motors")
            assert pid is not None
            import os

            # a SIGKILLed launcher delivers its PR_SET_PDEATHSIG once per thread that exits: the
            # signals after the first must not cut the node's idling short
            for _ in range(40 if how == "sigterm-burst-to-node" else 1):
                try:
                    os.kill(pid, signal.SIGTERM)
                except ProcessLookupError:
                    break
                time.sleep(0.001)
        rc = proc.wait(20)
    finally:
        proc.kill()
    text = out.text()
    print(text)
    assert rc == 1, text  # a node killed by SIGTERM, or a crashed source, fails the run
    twin.assert_idle_and_safe()
    assert "motors idle (confirmed by heartbeats)" in text
    if how == "source-crash":
        assert "commands source seq failed" in text


TWIN_NODE = '''
"""Test twin node: an ODriveDevice on this run's Zenoh hub (node.zenoh_endpoints[0])."""
import json
import sys
from dataclasses import dataclass
from swim_flow import NodeSpec, param


@dataclass
class Params:
    tests_dir: str = param("", "where test_odrive_device.py (the Spool model) lives")
    out: str = param("", "JSON file for the final axis states")


SPEC = NodeSpec(description="test twin motors", params=Params)


def run(node, params):
    sys.path.insert(0, params.tests_dir)
    import can
    from test_odrive_device import Spool
    from swim_twin.odrive_device import ODriveDevice

    bus = can.Bus(interface="swim_zenoh", channel="twin", endpoint=node.zenoh_endpoints[0])
    plant = Spool(2)
    dev = ODriveDevice(bus, [0, 1], plant, watchdog_timeout=0.3).start()
    try:
        for _ in node:
            pass
    finally:
        dev.close()
        st = [dev.status(n) for n in (0, 1)]
        applied = sorted({round(t, 6) for _, _, t in plant.history})
        json.dump({"states": [s.state.name for s in st], "errors": [s.error for s in st],
                   "torques": [s.torque for s in st], "applied": applied}, open(params.out, "w"))
        bus.shutdown()
'''


def test_an_empty_endpoint_puts_the_bus_on_the_runs_hub(tmp_path):
    """Motors and a twin node both connect to the launcher's hub and mesh through it."""
    (tmp_path / "twin_node.py").write_text(TWIN_NODE)
    (tmp_path / "seq_source.py").write_text(SOURCE)
    out = tmp_path / "twin.json"
    flow = tmp_path / "flow.yaml"
    flow.write_text(textwrap.dedent(f"""
        name: can-motor-hub
        nodes:
          - id: twin
            node: {tmp_path}/twin_node.py
            params: {{tests_dir: "{Path(__file__).parent}", out: "{out}"}}
          - id: seq
            node: {tmp_path}/seq_source.py
            params: {{rows: [[0.05, 0.07], [0.09, 0.11]]}}
          - id: motors
            node: can_motor
            params: {{finish_when_done: true, settle_s: 0.2, can_log: ""}}
            inputs:
              tick: timer/hz/10
              commands: seq/commands
            finishes_run: true
    """))
    r = subprocess.run([str(SWIM_FLOW), "run", str(flow), "--no-record"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    text = r.stdout + r.stderr
    print(text)
    assert r.returncode == 0, text
    hub = re.search(r"connected to (tcp/127\.0\.0\.1:\d+)\)", text)
    assert hub, text
    res = json.loads(out.read_text())
    assert res["states"] == ["IDLE", "IDLE"] and res["errors"] == [0, 0] and res["torques"] == [0.0, 0.0]
    assert {round(f32(v), 6) for v in (0.05, 0.07, 0.09, 0.11)} <= set(res["applied"])


def test_commands_are_checked_and_played_as_configured():
    import numpy as np

    from nodes.can_motor import Player, commands_rows, log_path
    from swim_flow.messages import Array

    chunk = Array(np.arange(30, dtype=np.float64).reshape(15, 2) / 100, kind="command_chunk")
    assert commands_rows(chunk, 2, 8) == (np.arange(16).reshape(8, 2) / 100).tolist()
    seq = Array(np.zeros((15, 2)), kind="command_sequence")
    assert len(commands_rows(seq, 2, 8)) == 15  # a sequence plays whole
    for value, why in [(Array(np.zeros((3, 3)), kind="command_chunk"), r"shape \(3, 3\), expected \(N, 2\)"),
                       (Array(np.zeros((0, 2)), kind="command_chunk"), "N >= 1"),
                       (Array(np.zeros(2), kind="command_chunk"), r"shape \(2,\)"),
                       (Array(np.array([[0.1, np.inf]]), kind="command_chunk"), "row 0 column 1 is inf"),
                       (Array(np.zeros((2, 2)), kind=None), "kind None is not one of"),
                       (Array(np.zeros((2, 2), dtype=np.complex64), kind="command_chunk"), "not real numeric")]:
        with pytest.raises(ValueError, match=why):
            commands_rows(value, 2, 0)
    p = Player(2, 0, "hold")
    assert p.next_row() == ([0.0, 0.0], False)
    p.load(Array(np.array([[0.1, 0.2], [0.3, 0.4]]), kind="command_sequence"))
    assert p.next_row() == ([0.1, 0.2], False) and p.next_row() == ([0.3, 0.4], True)
    assert p.next_row() == ([0.3, 0.4], False)  # hold
    with pytest.raises(ValueError):
        p.load(Array(np.array([[np.nan, 0.0]]), kind="command_sequence"))
    assert p.next_row() == ([0.3, 0.4], False)  # a refused message changes nothing
    z = Player(2, 0, "zero")
    z.load(Array(np.array([[0.1, 0.2]]), kind="command_chunk"))
    assert z.next_row() == ([0.1, 0.2], False) and z.next_row() == ([0.0, 0.0], False)
    assert log_path("logs/{run_id}-{node}.log", "r1", "motors") == "logs/r1-motors.log"
    assert log_path("", "r1", "motors") is None
    with pytest.raises(ValueError, match="only {run_id} and {node}"):
        log_path("logs/{date}.log", "r1", "motors")
