"""The twin rig as hardware is reached: its camera stream, its CAN bus, its experimenter channel.

The rig runs in this process (so the test can look at the true state, as a person in the lab
would); the host side runs as real dataflow processes: the `camera` and `can_motor` nodes.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from spirob.sampling import get_condition
from swim_hardware.camera import FrameGrabber
from swim_hardware.odrive.protocol import AxisState
from swim_twin.experimenter import ExperimenterClient, ExperimenterError
from twin_helpers import node_pid, running_rig, wait_until

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
SWIM_FLOW = Path(sys.executable).with_name("swim-flow")
WATCHDOG = 0.3


@pytest.fixture
def rig():
    with running_rig("grasping", 58, fps=15, placement_seed=1, watchdog_timeout=WATCHDOG) as r:
        yield r


def test_experimenter_channel_lays_out_resets_places_the_board_and_judges(rig):
    ex = ExperimenterClient(rig.experimenter_url)
    spec = get_condition("reaching", "test", 4)
    placed = ex.layout(spec, placement_seed=3)
    assert placed["condition_id"] == spec.condition_id
    moved = [abs(p["x"] - o.x) + abs(p["y"] - o.y) for p, o in zip(placed["objects"], spec.objects)]
    assert all(0 < m <= 0.01 for m in moved), moved  # hand placement: close, never exact
    v = ex.verdict()
    assert v["task"] == "reaching" and v["success"] is False and v["condition_id"] == spec.condition_id
    truth = ex.truth()
    assert np.asarray(truth["backbone"]).shape == (26, 2) and np.asarray(truth["objects"]).shape == (len(spec.objects), 3)
    ex.place_board([0.2, 0.17, 0.003, 0.0, 0.0, 0.0])
    with rig.plant.lock:
        assert np.allclose(rig.plant.env.data.mocap_pos[0], [0.2, 0.17, 0.003])
    ex.place_board(None)
    with rig.plant.lock:
        assert rig.plant.env.data.mocap_pos[0][2] < 0  # parked under the table
    ex.reset()
    st = ex.status()
    assert st["condition_id"] == spec.condition_id and st["plant"]["steps"] > 0


@pytest.mark.parametrize("path, body, message", [
    ("/layout", {}, "layout: body needs 'scene'"),
    ("/layout", {"scene": {"task": "reaching", "instruction": "x", "colour": 1}}, "colour"),
    ("/board", {"pose": [1, 2, 3]}, "board pose: expected [x, y, z, roll, pitch, yaw]"),
    ("/nowhere", {}, "no such request POST /nowhere"),
])
def test_experimenter_channel_refuses_bad_requests_and_keeps_serving(rig, path, body, message):
    ex = ExperimenterClient(rig.experimenter_url)
    with pytest.raises(ExperimenterError) as info:
        ex._call("POST", path, body)
    assert message in str(info.value)
    assert ex.status()["condition_id"] == "grasping-test-0058"


def test_the_camera_stream_shows_the_trial_at_its_rate(rig):
    grabber = FrameGrabber(rig.camera_url, stall_timeout_s=1.0)
    try:
        first = grabber.read(timeout=5.0)
        time.sleep(1.0)
        last = grabber.read(timeout=2.0, newer_than=first.seq)
    finally:
        grabber.close()
    assert first.rgb.shape == (480, 640, 3)
    rate = (last.seq - first.seq) / (last.capture_time - first.capture_time)
    assert 3 <= rate <= 18, rate  # configured 15 fps, never faster; a loaded machine renders late
    hsv_green = (first.rgb[..., 1].astype(int) - first.rgb[..., 0] > 60).sum()
    assert hsv_green > 300  # the green hexagonal prism of condition 58 is in view


SOURCE = '''
from dataclasses import dataclass
from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array


@dataclass
class Params:
    rows: list[list[float]] = param(default_factory=list, help="(N, 2) torques")


SPEC = NodeSpec(description="sends one command sequence", params=Params, outputs={"commands": Port("", (Array,))})


def run(node, params):
    import numpy as np
    node.send_output("commands", Array(np.asarray(params.rows, float), kind="command_sequence"))
    for _ in node:
        pass
'''


def _flow(tmp_path: Path, rig, rows: list[list[float]]) -> Path:
    (tmp_path / "source.py").write_text(SOURCE)
    flow = tmp_path / "flow.yaml"
    flow.write_text(textwrap.dedent(f"""
        name: twin-host
        nodes:
          - id: camera
            node: camera
            params: {{source: "{rig.camera_url}", stall_timeout_s: 1.0}}
          - id: seq
            node: {tmp_path}/source.py
            params: {{rows: {json.dumps(rows)}}}
          - id: motors
            node: can_motor
            params: {{endpoint: "{rig.endpoint}", home_lengths: [0.40248445, 0.40248445],
                      can_log: "{tmp_path}/can.log"}}
            inputs: {{tick: timer/hz/10, commands: seq/commands}}
            finishes_run: true
        """))
    return flow


def _launch(flow: Path, run_id: str, tmp_path: Path) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([str(SWIM_FLOW), "run", str(flow), "--run-id", run_id, "--record",
                             str(tmp_path / "run.rrd"), "--summary", str(tmp_path / "summary.json")],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True).start()
    return proc, lines


def _pulling(rig) -> bool:
    return rig.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL and rig.plant.truth()["applied_torque"][0] > 0.02


def test_killing_the_motor_process_lets_the_twins_watchdog_zero_the_torque(rig, tmp_path):
    run_id = f"t-{uuid.uuid4().hex[:10]}"
    proc, lines = _launch(_flow(tmp_path, rig, [[0.04, 0.0]] * 200), run_id, tmp_path)
    try:
        assert wait_until(lambda: _pulling(rig), 30.0), "".join(lines)
        pid = node_pid(run_id, "motors")
        assert pid is not None
        import os

        os.kill(pid, signal.SIGKILL)
        killed = time.monotonic()
        assert wait_until(lambda: rig.device.status(0).state is AxisState.IDLE, 2.0, 0.002)
        idle_after = time.monotonic() - killed
        proc.wait(30)
    finally:
        proc.kill()
    st = rig.device.status(0)
    assert st.watchdog_expiries >= 1 and st.error != 0 and st.torque == 0.0  # latched until Clear_Errors
    # the last frame came up to one 0.1 s tick before the kill; the watchdog fires 0.3 s after it
    assert idle_after <= WATCHDOG + 0.1, idle_after
    assert wait_until(lambda: rig.plant.truth()["applied_torque"][0] < 1e-3, 1.0)  # the tendon relaxes


def test_ctrl_c_while_playing_leaves_zero_torque_idle_axes_and_a_complete_recording(rig, tmp_path):
    from swim_flow.rrd import topic_counts

    run_id = f"t-{uuid.uuid4().hex[:10]}"
    proc, lines = _launch(_flow(tmp_path, rig, [[0.03, 0.01]] * 200), run_id, tmp_path)
    try:
        assert wait_until(lambda: _pulling(rig), 30.0), "".join(lines)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(30)
    finally:
        proc.kill()
    text = "".join(lines)
    assert rc == 0, text
    for n in (0, 1):
        st = rig.device.status(n)
        assert st.state is AxisState.IDLE and st.error == 0 and st.torque == 0.0, (n, st)
    summary = json.loads((tmp_path / "summary.json").read_text())
    counts = topic_counts(str(tmp_path / "run.rrd"))
    for node_id, node in summary["nodes"].items():
        for out, n in node["out"].items():
            assert counts.get(f"{node_id}/{out}", 0) == n, (node_id, out, n, counts)
    assert summary["nodes"]["camera"]["out"]["frame"] > 5


def test_the_referee_judges_the_pose_the_robot_was_driven_to_not_the_relaxed_one(rig, tmp_path):
    ex = ExperimenterClient(rig.experimenter_url)
    spec = get_condition("packing", "test", 0)  # "coil up towards the left"
    ex.layout(spec, placement_seed=0)
    assert ex.verdict()["judged"].startswith("now")  # not driven yet
    run_id = f"t-{uuid.uuid4().hex[:10]}"
    flow = _flow(tmp_path, rig, [[0.12, 0.0]] * 30).read_text().replace(
        "can_log:", "finish_when_done: true, settle_s: 0.5, can_log:")
    (tmp_path / "flow.yaml").write_text(flow)
    proc, lines = _launch(tmp_path / "flow.yaml", run_id, tmp_path)
    assert proc.wait(60) == 0, "".join(lines)
    assert wait_until(lambda: rig.device.status(0).state is AxisState.IDLE, 2.0)
    time.sleep(1.5)  # unpowered, the springs straighten the body again
    v = ex.verdict()
    assert v["judged"] == "at the end of driving" and v["success"], v
    relaxed = rig.plant.verdict()
    assert not relaxed.success and abs(relaxed.metrics["bend_deg"]) < abs(v["metrics"]["bend_deg"]) / 2, relaxed
    ex.reset()  # a new trial forgets the last one's driven pose
    assert ex.verdict()["judged"].startswith("now")
