"""The two deployments end to end, as a user runs them: real dataflow runs against the twin.

A tiny, briefly trained checkpoint stands in for the shipped one (what is tested is the
deployment, not the policy's skill). The twin runs in a process of its own at raised priority
(as the dataflows run the twin node, so the 0.5 s heartbeat limit does not hang on this process's
GIL), and the test watches its motor controllers through it the way a person watches the robot;
the dataflows are the shipped ones, configured for the trial by ``swim_twin.trials.trial_flow``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from spirob.sampling import get_condition
from swim_twin.trials import trial_flow
from swim_flow.rrd import rows, topic_counts
from swim_hardware.odrive.protocol import AxisState

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "twin"))
from policy_helpers import tiny_config  # noqa: E402
from twin_helpers import node_pid, rig_process, wait_until  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SWIM_FLOW = Path(sys.executable).with_name("swim-flow")
pytestmark = [pytest.mark.timeout(240)]
CONDITION = 58  # grasp green hexagonal prism


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from swim_demos.generate import GenerateConfig, generate
    from swim_vla.train import train

    root = tmp_path_factory.mktemp("deploy")
    generate(GenerateConfig(out=str(root / "demos"), tasks=("packing",), conditions=1, workers=1,
                            n_per_condition=2, progress=False))
    locator = {"locator.enabled": True, "locator.image_size": 32, "locator.channels": 8}  # as shipped: with a locator
    res = train(tiny_config("swim_vla", **{"train.batch_size": 4}, **locator), root / "run", data_dir=root / "demos",
                steps=3, progress=False)
    return Path(res["policy"]).with_name("policy_diagnostics")


def _variant(checkpoint: Path, option: str) -> Path:
    """A checkpoint like ``checkpoint`` with one proprio option on, trained on the same demonstrations."""
    from swim_vla.train import train

    root = checkpoint.parents[1]
    res = train(tiny_config("swim_vla", **{option: True, "train.batch_size": 4}), root / f"{option}_run",
                data_dir=root / "demos", steps=3, progress=False)
    return Path(res["policy"])


@pytest.fixture(scope="module")
def clock_checkpoint(checkpoint) -> Path:
    """The same, reading the episode clock."""
    return _variant(checkpoint, "episode_clock")


@pytest.fixture(scope="module")
def last_command_checkpoint(checkpoint) -> Path:
    """The same, reading the last command sent."""
    return _variant(checkpoint, "previous_command")


@pytest.fixture
def rig():
    with rig_process("grasping", CONDITION, fps=15, placement_seed=CONDITION) as r:
        yield r


def _flow(tmp_path: Path, name: str, rig, checkpoint: Path, **params) -> Path:
    flow = yaml.safe_load((ROOT / "dataflows" / f"{name}.yaml").read_text())
    spec = get_condition("grasping", "test", CONDITION)
    tflow = trial_flow(flow, spec, rig.urls, None)
    for node in tflow["nodes"]:
        node["params"].update(params.get(node["id"], {}))
        if node["node"] == "policy":
            node["params"]["checkpoint"] = str(checkpoint)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(tflow, sort_keys=False))
    return path


class Run:
    def __init__(self, flow: Path, tmp_path: Path) -> None:
        self.rrd, self.summary = tmp_path / "run.rrd", tmp_path / "summary.json"
        self.run_id = f"t-{os.getpid()}-{time.monotonic_ns() % 10**8}"
        self.proc = subprocess.Popen([str(SWIM_FLOW), "run", str(flow), "--record", str(self.rrd), "--summary",
                                      str(self.summary), "--run-id", self.run_id], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._t = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stdout.readline, "")), daemon=True)
        self._t.start()

    def wait(self, timeout: float = 120) -> int:
        try:
            return self.proc.wait(timeout)
        finally:
            self.proc.kill()
            self._t.join(5)

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def pid_of(self, node_id: str) -> int | None:
        return node_pid(self.run_id, node_id)


def _idle(rig) -> bool:
    return all(rig.device.status(n).state is AxisState.IDLE and rig.device.status(n).torque == 0.0 for n in (0, 1))


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.parametrize("tries", [1, 2])
def test_swim_plans_virtually_then_plays_the_whole_sequence_open_loop(rig, checkpoint, tmp_path, tries):
    run = Run(_flow(tmp_path, "swim", rig, checkpoint, virtual_world={"max_steps": 16, "tries": tries}), tmp_path)
    rc = run.wait()
    assert rc == 0, run.text
    counts = topic_counts(run.rrd)
    assert counts["segmenter/scene"] == 1 and counts["virtual_world/sequence"] == 1
    scene = json.loads(rows(run.rrd, "segmenter/scene", "TextDocument:text")[0][1][0])
    assert scene["objects"][[o["role"] for o in scene["objects"]].index("target")]["shape"] == "hexagonal_prism"
    U = [v for _, v in rows(run.rrd, "virtual_world/executed", "Scalars:scalars")]
    sent = [v for _, v in rows(run.rrd, "motors/executed", "Scalars:scalars")]
    assert len(U) == 16
    # open loop: the motors sent exactly U, in order, once each (then held its last command)
    first = next(i for i, v in enumerate(sent) if np.allclose(v, U[0], atol=1e-6))
    assert np.allclose(sent[first:first + 16], U, atol=1e-6)
    plan = json.loads(rows(run.rrd, "virtual_world/plan", "TextDocument:text")[0][1][0])
    # a 1.6 s sequence never grasps virtually: every try is made, and the first one's U is sent
    assert not plan["virtual_success"] and plan["tries"] == len(plan["try_reasons"]) == tries
    assert plan["sent_try"] == 0 and plan["queries"] == 2 * tries
    assert counts.get("policy/chunk", 0) == 0 and counts["policy/reply"] == counts["virtual_world/request"] == 2 * tries
    # the recording holds the sent try only: its VSP anchors over its queried frames, its steps
    assert counts["virtual_world/anchors"] == 2
    # each anchor set shares its sim time with the frame it was predicted from; every step has a frame
    anchor_t = [t for t, _ in rows(run.rrd, "virtual_world/anchors", "Points2D:positions", timeline="sim_time")]
    query_t = [t for t, _ in rows(run.rrd, "virtual_world/query_frame", "EncodedImage:media_type",
                                      timeline="sim_time")]
    target_t = [t for t, _ in rows(run.rrd, "virtual_world/target", "Points2D:positions", timeline="sim_time")]
    assert anchor_t == query_t == target_t == [0, 800_000_000]  # and where each query located the target
    assert counts["virtual_world/frame"] == 16 + 1
    assert plan["steps"] == 16 and plan["planning_s"] > 0
    assert _idle(rig)


@pytest.mark.slow
@pytest.mark.ci
def test_direct_plays_8_of_each_15_and_requeries_on_the_newest_frame(rig, checkpoint, tmp_path):
    run = Run(_flow(tmp_path, "direct", rig, checkpoint, policy={"max_queries": 3}), tmp_path)
    rc = run.wait()
    assert rc == 0, run.text
    counts = topic_counts(run.rrd)
    assert counts["policy/chunk"] == 3 and counts["motors/played"] == 3
    lat = [v for _, v in rows(run.rrd, "policy/latency", "Scalars:scalars")]
    assert len(lat) == 3 and all(v[0] > 0 and v[3] >= 0 for v in lat)  # compute ms, image age ms
    assert counts["policy/view"] == counts["policy/anchors"] == counts["policy/target"] == 3
    for _, xy in rows(run.rrd, "policy/target", "Points2D:positions"):  # over the 256x256 view it saw
        assert np.all((np.asarray(xy) >= 0) & (np.asarray(xy) <= 256))
    assert _idle(rig)


@pytest.mark.slow
@pytest.mark.ci
def test_both_deployments_give_a_clock_checkpoint_the_commands_played_so_far(rig, clock_checkpoint, tmp_path):
    # SWIM: each request carries the virtual rollout's count (a request without it is refused)
    run = Run(_flow(tmp_path, "swim", rig, clock_checkpoint, virtual_world={"max_steps": 16}), tmp_path)
    assert run.wait() == 0, run.text
    assert topic_counts(run.rrd)["policy/reply"] == 2
    # direct: the policy node counts the control steps since its first chunk went out
    (tmp_path / "direct").mkdir()
    run = Run(_flow(tmp_path / "direct", "direct", rig, clock_checkpoint, policy={"max_queries": 3}), tmp_path / "direct")
    assert run.wait() == 0, run.text
    steps = [int(line.rsplit(" ", 1)[1]) for line in run.text.splitlines() if "at episode step" in line]
    assert len(steps) == 3 and steps[0] == 0, run.text
    assert all(6 <= b - a <= 14 for a, b in zip(steps, steps[1:])), steps  # one chunk of 8 played between


@pytest.mark.slow
def test_both_deployments_give_a_last_command_checkpoint_the_torques_sent(rig, last_command_checkpoint, tmp_path):
    # SWIM: each request carries the virtual rollout's last executed command (one without is refused)
    run = Run(_flow(tmp_path, "swim", rig, last_command_checkpoint, virtual_world={"max_steps": 16}), tmp_path)
    assert run.wait() == 0, run.text
    assert topic_counts(run.rrd)["policy/reply"] == 2
    sent = [json.loads(v[0])["previous_command"] for _, v in rows(run.rrd, "virtual_world/request", "TextDocument:text")]
    U = [v for _, v in rows(run.rrd, "virtual_world/executed", "Scalars:scalars")]
    assert len(sent) == 2 and len(U) == 16
    np.testing.assert_array_equal(sent[0], [0.0, 0.0])
    np.testing.assert_allclose(sent[1], U[7], atol=1e-6)  # the last command of the first chunk
    # direct: the policy node reads the motors' executed torques, the ones in effect at the query
    (tmp_path / "direct").mkdir()
    run = Run(_flow(tmp_path / "direct", "direct", rig, last_command_checkpoint, policy={"max_queries": 3}),
              tmp_path / "direct")
    assert run.wait() == 0, run.text
    seen = [np.array(line.split()[-2:], float) for line in run.text.splitlines() if "after command" in line]
    assert len(seen) == 3, run.text
    np.testing.assert_array_equal(seen[0], [0.0, 0.0])  # before the first chunk nothing was sent
    from swim_deploy.compare import _tensor

    chunks = [_tensor(v) for _, v in rows(run.rrd, "policy/chunk", "Tensor:data")]
    for k in (1, 2):  # the 8th row of the chunk before, as the motors clamped and sent it
        np.testing.assert_allclose(seen[k], np.clip(chunks[k - 1][7], 0.0, 0.15), atol=1e-6)
    # a direct flow that does not wire the motors' torques to such a checkpoint is refused at start
    flow = yaml.safe_load(_flow(tmp_path / "direct", "direct", rig, last_command_checkpoint).read_text())
    next(n for n in flow["nodes"] if n["id"] == "policy")["inputs"].pop("executed")
    (tmp_path / "unwired").mkdir()
    (tmp_path / "unwired" / "direct.yaml").write_text(yaml.safe_dump(flow, sort_keys=False))
    run = Run(tmp_path / "unwired" / "direct.yaml", tmp_path / "unwired")
    assert run.wait() != 0
    assert "wire the policy node's `executed` input" in run.text, run.text


@pytest.mark.slow
def test_a_target_that_is_not_there_is_refused_before_any_motion(rig, checkpoint, tmp_path):
    run = Run(_flow(tmp_path, "swim", rig, checkpoint, segmenter={"instruction": "grasp the red cylinder"}), tmp_path)
    rc = run.wait()
    assert rc == 1
    assert "no red cylinder" in run.text, run.text
    sent = [v for _, v in rows(run.rrd, "motors/executed", "Scalars:scalars")] if run.rrd.exists() else []
    assert all(np.allclose(v, 0.0) for v in sent)
    assert _idle(rig)


@pytest.mark.slow
def test_a_policy_that_dies_mid_run_leaves_zero_torque_within_0_3_s(rig, checkpoint, tmp_path):
    run = Run(_flow(tmp_path, "direct", rig, checkpoint, policy={"max_queries": 100}), tmp_path)
    try:
        assert wait_until(lambda: rig.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL
                          and run.pid_of("policy") is not None and "loaded" in run.text, 60), run.text
        time.sleep(1.0)
        os.kill(run.pid_of("policy"), signal.SIGKILL)
        killed = time.monotonic()
        assert wait_until(lambda: _idle(rig), 2.0)
        zero_after = time.monotonic() - killed
    finally:
        rc = run.wait()
    assert rc == 1 and "node 'policy'" in run.text, run.text
    assert zero_after <= 0.3, zero_after


@pytest.mark.slow
def test_a_stalled_camera_stops_the_run_safely(rig, checkpoint, tmp_path):
    run = Run(_flow(tmp_path, "direct", rig, checkpoint, policy={"max_queries": 100}), tmp_path)
    try:
        assert wait_until(lambda: rig.device.status(0).state is AxisState.CLOSED_LOOP_CONTROL
                          and "loaded" in run.text, 60), run.text
        time.sleep(0.5)
        rig.stream.close()  # the camera cable is pulled
        assert wait_until(lambda: _idle(rig), 5.0)
    finally:
        rc = run.wait()
    assert rc == 1 and "camera" in run.text and ("lost" in run.text or "stalled" in run.text), run.text
