"""A deployment split over two hosts (two launchers on loopback) with the real motor node.

The robot PC runs the camera and the CAN motor node, the "GPU host" runs the commands source
(a policy stand-in that streams chunks): whichever launcher is SIGKILLed, the robot ends at zero
torque with its axes idle — set by the motor node itself (not left to the controllers' watchdog)
when the GPU host goes, and by the motor node's SIGTERM handling (PR_SET_PDEATHSIG) when the
robot PC's own launcher goes — and the surviving launcher reports the lost host and stops.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest

from swim_flow.transport import free_port
from swim_hardware.odrive.protocol import AxisState
from twin_helpers import rig_process, wait_until

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]

SOURCE = '''
import time
from dataclasses import dataclass
from swim_flow import NodeSpec, Port
from swim_flow.messages import Array
SPEC = NodeSpec(description="streams 15-command chunks", inputs={"tick": Port("", timer=True)},
                outputs={"commands": Port("", (Array,))})
def run(node, params):
    import numpy as np
    for ev in node:
        if ev.type == "INPUT":
            chunk = np.tile([0.03, 0.005], (15, 1))
            node.send_output("commands", Array(chunk, kind="command_chunk"))
'''


@pytest.fixture
def rig():
    with rig_process("reaching", 2, fps=10) as r:
        yield r


class Host:
    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", *args], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[tuple[float, str]] = []
        threading.Thread(target=lambda: [self.lines.append((time.monotonic(), ln)) for ln in self.p.stdout],
                         daemon=True).start()

    def line_time(self, text: str, timeout: float) -> float | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, ln in list(self.lines):
                if text in ln:
                    return t
            time.sleep(0.01)
        return None

    @property
    def text(self) -> str:
        return "".join(ln for _, ln in self.lines)


@pytest.mark.parametrize("victim", ["gpu-host", "robot-pc"])
def test_a_killed_host_leaves_the_robot_at_zero_torque_and_idle(rig, tmp_path, victim):
    (tmp_path / "source.py").write_text(SOURCE)
    flow = tmp_path / "split.yaml"
    flow.write_text(textwrap.dedent(f"""
        name: split
        zenoh: {{lease_s: 1.0}}
        recording: {{enabled: false}}
        nodes:
          - id: camera
            node: camera
            params: {{source: "{rig.camera_url}", stall_timeout_s: 1.0}}
          - id: planner
            node: {tmp_path}/source.py
            inputs: {{tick: timer/millis/800}}
          - id: motors
            node: can_motor
            nice: -5              # as in the deployment dataflows: the control loop keeps its ticks under load
            params: {{endpoint: "{rig.endpoint}", play: 8, can_log: ""}}
            inputs: {{tick: timer/hz/10, commands: planner/commands}}
        """))
    run_id, ep = f"t-{uuid.uuid4().hex[:8]}", f"tcp/127.0.0.1:{free_port()}"
    robot = Host([str(flow), "--run-id", run_id, "--nodes", "camera,motors", "--listen", ep])
    gpu = Host([str(flow), "--run-id", run_id, "--nodes", "planner", "--connect", ep])
    try:
        assert wait_until(lambda: rig.plant.truth()["applied_torque"][0] > 0.02, 60), robot.text + gpu.text
        dead, alive = (gpu, robot) if victim == "gpu-host" else (robot, gpu)
        t0 = time.monotonic()
        dead.p.kill()
        assert wait_until(lambda: all(rig.device.status(n).state is AxisState.IDLE for n in (0, 1)), 3.0)
        idle_after = time.monotonic() - t0
        reported = alive.line_time("ERROR: lost host", 10)
        assert reported is not None and reported - t0 < 2.0, alive.text
        assert alive.p.wait(30) == 1, alive.text
    finally:
        for h in (robot, gpu):
            h.p.kill()
    for n in (0, 1):
        st = rig.device.status(n)
        assert st.torque == 0.0 and st.watchdog_expiries == 0, (victim, n, st)  # the node did it
    assert idle_after < 1.5, idle_after
    print(f"\n{victim} killed: motors idle after {idle_after:.3f} s, reported after {reported - t0:.3f} s")
