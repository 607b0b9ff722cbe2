"""End-to-end runs with real node processes and real Zenoh on loopback."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from swim_flow import rrd

from flow_helpers import ROOT, cli, describe, load_summary, processes_with, write_flow


def test_pingpong_end_to_end_and_recording_is_complete(tmp_path, run_id):
    rec, summ = tmp_path / "pp.rrd", tmp_path / "summary.json"
    r = cli("run", "dataflows/examples/pingpong.yaml", "--record", str(rec), "--summary", str(summ),
            "--run-id", run_id, "--set", "sink.count=25")
    assert r.returncode == 0, r.stderr
    s = load_summary(summ)
    assert s["stop_reason"].startswith("finishing nodes done")
    assert s["nodes"]["sink"]["state"] == "done" and s["nodes"]["sink"]["in"]["in"] == 25
    assert "[sink] INFO sink: received 25 messages" in r.stderr  # logs forwarded with node id
    sent = {f"{n}/{o}": c for n, st in s["nodes"].items() for o, c in st["out"].items()}
    assert sent["source/frame"] >= 25 and sent["sink/count"] == 25
    in_file = rrd.topic_counts(rec)
    assert in_file == sent  # every message published is in the recording
    assert s["recording"]["counts"] == sent  # and the recorder counted the same
    assert s["recording"]["complete"] is True, s["recording"]  # it finished: file closed, footer written
    assert {"wall_time", "seq", "sim_time"} <= rrd.timelines(rec) and rrd.has_blueprint(rec)
    viewer = shutil.which("rerun", path=os.path.dirname(sys.executable)) or shutil.which("rerun")
    if viewer:  # the viewer's own loader accepts the file
        v = subprocess.run([viewer, "rrd", "verify", str(rec)], capture_output=True, text=True, timeout=60)
        assert v.returncode == 0, v.stdout + v.stderr
    assert not processes_with(run_id)


def test_crashing_node_stops_run_nonzero_with_traceback(tmp_path, run_id):
    flow = write_flow(tmp_path, """
        name: crash
        nodes:
          - id: boom
            node: @NODES@/crasher.py
            params: {fail_after: 2}
            inputs: {tick: timer/hz/20}
          - id: sink
            node: count_sink
            inputs: {in: boom/out}
        """)
    t0 = time.monotonic()
    r = cli("run", str(flow), "--no-record", "--run-id", run_id, "--quiet")
    assert r.returncode == 1
    assert "[boom] Traceback (most recent call last):" in r.stderr
    assert "[boom] RuntimeError: deliberate failure after 2 ticks" in r.stderr
    assert "ERROR: node 'boom' exited with code 1" in r.stderr
    assert time.monotonic() - t0 < 30
    assert not processes_with(run_id)


def test_restart_on_failure_and_downstream_event(tmp_path, run_id):
    marker = tmp_path / "failed-once"
    flow = write_flow(tmp_path, f"""
        name: restart
        nodes:
          - id: flaky
            node: @NODES@/crasher.py
            params: {{fail_after: 2, marker: "{marker}", total: 4}}
            inputs: {{tick: timer/hz/20}}
            restart: {{policy: on-failure, max_restarts: 2, backoff_s: 0.1}}
          - id: sink
            node: count_sink
            inputs: {{in: flaky/out}}
            finishes_run: true
        """)
    summ = tmp_path / "s.json"
    r = cli("run", str(flow), "--no-record", "--run-id", run_id, "--summary", str(summ))
    assert r.returncode == 0, r.stderr
    assert marker.exists()
    s = load_summary(summ)
    assert s["nodes"]["flaky"]["restarts"] == 1
    assert "restarting in 0.10 s (restart 1/2)" in r.stderr
    assert "[flaky] RuntimeError: deliberate failure after 2 ticks" in r.stderr
    assert "[sink] WARNING sink: UPSTREAM_RESTARTED from flaky on in" in r.stderr
    assert "[sink] WARNING sink: INPUT_CLOSED from flaky on in" in r.stderr
    # the sink saw the restart event, then the clean end of stream, and ended the run
    assert s["nodes"]["sink"]["out"]["status"] >= 2
    assert s["nodes"]["sink"]["in"]["in"] == 2 + 4


def test_restart_limit_exhausted_fails(tmp_path, run_id):
    flow = write_flow(tmp_path, """
        name: exhaust
        nodes:
          - id: flaky
            node: @NODES@/crasher.py
            params: {fail_after: 1}
            inputs: {tick: timer/hz/50}
            restart: {policy: on-failure, max_restarts: 1, backoff_s: 0}
        """)
    r = cli("run", str(flow), "--no-record", "--run-id", run_id, "--quiet")
    assert r.returncode == 1 and "after 1 restarts" in r.stderr


def test_stop_after(tmp_path, run_id):
    summ = tmp_path / "s.json"
    t0 = time.monotonic()
    r = cli("run", "dataflows/examples/pingpong.yaml", "--no-record", "--stop-after", "1.5", "--set", "sink.count=0",
            "--run-id", run_id, "--summary", str(summ), "--quiet")
    dt = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    s = load_summary(summ)
    assert s["stop_reason"] == "--stop-after 1.5 s"
    assert all(n["state"] in ("stopped", "done") for n in s["nodes"].values())
    assert 10 <= s["nodes"]["sink"]["in"]["in"] <= 40  # ~20 Hz for 1.5 s
    assert dt < 20
    assert not processes_with(run_id)


def _start_launcher(tmp_path, run_id, extra=()):
    rec = tmp_path / "sig.rrd"
    p = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", "dataflows/examples/pingpong.yaml",
                          "--set", "sink.count=0", "--run-id", run_id, "--record", str(rec), *extra],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    for line in p.stdout:
        if "started" in line or time.monotonic() > deadline:
            break
    time.sleep(1.0)
    assert len(processes_with(run_id)) == 5  # 4 nodes + recorder
    return p, rec


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_signal_stops_cleanly_without_orphans(tmp_path, run_id, sig):
    p, rec = _start_launcher(tmp_path, run_id)
    p.send_signal(sig)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 0, out
    assert "run stopped (" in out
    assert not processes_with(run_id)
    counts = rrd.topic_counts(rec)  # flushed on stop
    assert counts.get("source/frame", 0) >= 10


def test_sigkill_of_launcher_leaves_no_orphans(tmp_path, run_id):
    p, rec = _start_launcher(tmp_path, run_id)
    p.kill()
    p.wait()
    deadline = time.monotonic() + 10
    while processes_with(run_id) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = processes_with(run_id)
    assert not left, f"still running 10 s after the launcher was killed: {describe(left)}"  # CI saw 1 once, under load
    # the recorder got SIGTERM through PR_SET_PDEATHSIG and still flushed its file
    assert rrd.topic_counts(rec).get("source/frame", 0) >= 10


def test_malformed_messages_are_dropped_and_counted(tmp_path, run_id):
    flow = write_flow(tmp_path, """
        name: inject
        nodes:
          - id: bad
            node: @NODES@/injector.py
            params: {valid: 6}
            inputs: {tick: timer/hz/20}
          - id: sink
            node: @NODES@/typed_sink.py
            params: {count: 6}
            inputs: {in: bad/out}
            finishes_run: true
        """)
    summ, rec = tmp_path / "s.json", tmp_path / "inj.rrd"
    r = cli("run", str(flow), "--record", str(rec), "--run-id", run_id, "--summary", str(summ))
    assert r.returncode == 0, r.stderr
    s = load_summary(summ)
    assert s["nodes"]["sink"]["in"]["in"] == 6 and s["nodes"]["sink"]["state"] == "done"
    assert s["nodes"]["sink"]["rejected"] == 5 * 6  # 4 malformed + 1 wrong type before each valid one
    # logged once per kind, not once per message
    assert r.stderr.count("dropping malformed message on input 'in'") == 1
    assert r.stderr.count("dropping wrong-type message on input 'in'") == 1
    # the recorder also survived: it kept the 6 valid arrays and the 6 texts
    assert rrd.topic_counts(rec)["bad/out"] == 12


def test_two_launchers_share_one_run_over_an_endpoint(tmp_path, run_id):
    """Multi-host set-up on loopback: host A runs source+ping, host B pong+sink, joined by an endpoint.
    A records: its recording has every message of both hosts (the counts say so)."""
    from swim_flow.transport import free_port

    ep, rec = f"tcp/127.0.0.1:{free_port()}", tmp_path / "a.rrd"
    common = ["dataflows/examples/pingpong.yaml", "--run-id", run_id, "--quiet"]
    a = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", *common, "--nodes", "source,ping",
                          "--listen", ep, "--record", str(rec), "--stop-after", "60",
                          "--summary", str(tmp_path / "a.json")],
                         cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        summ = tmp_path / "b.json"
        b = cli("run", *common, "--nodes", "pong,sink", "--connect", ep, "--no-record", "--summary", str(summ),
                "--set", "sink.count=15")
        assert b.returncode == 0, b.stderr
        s = load_summary(summ)
        assert set(s["nodes"]) == {"pong", "sink"}
        assert s["nodes"]["sink"]["state"] == "done" and s["nodes"]["sink"]["in"]["in"] == 15
        # B's stop reaches A's nodes too (same run id), so A ends by itself, cleanly
        out, _ = a.communicate(timeout=30)
    finally:
        if a.poll() is None:
            a.kill()
    assert a.returncode == 0, out
    sa = load_summary(tmp_path / "a.json")
    assert sa["stop_reason"] == "all nodes done"
    sent = {f"{n}/{o}": c for summ in (sa, s) for n, st in summ["nodes"].items() for o, c in st["out"].items()}
    assert sent["pong/out"] >= 15 and sent["sink/count"] == 15
    assert rrd.topic_counts(rec) == sent  # B's topics too, complete
    assert sa["recording"]["counts"] == sent
    assert not processes_with(run_id)


def test_ctrl_c_during_start_up_stops_promptly(tmp_path, run_id):
    """Start-up that cannot finish (ping's neighbour pong is on another 'host' that never comes):
    Ctrl-C must stop it now, not after the 30 s ready timeout, and leave no process behind."""
    p = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", "dataflows/examples/pingpong.yaml",
                          "--nodes", "source,ping", "--run-id", run_id, "--no-record"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    while len(processes_with(run_id)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.5)  # the nodes are up, subscribed and waiting for pong
    assert p.poll() is None
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=30)
    assert time.monotonic() - t0 < 5, out
    assert p.returncode == 0, out
    assert "run stopped (Ctrl-C during start-up)" in out
    assert "not ready" not in out
    assert not processes_with(run_id)


def test_ctrl_c_while_the_launcher_exits_does_not_kill_it(tmp_path, run_id):
    """SIGINT keeps arriving after the run has stopped by itself (a user or a supervisor pressing
    Ctrl-C as it ends): the launcher still exits with the run's own exit code, not -SIGINT."""
    p = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", "dataflows/examples/pingpong.yaml",
                          "--set", "sink.count=5", "--run-id", run_id, "--no-record"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in p.stdout:
        lines.append(line)
        if "run stopped (" in line:
            break
    assert "finishing nodes done" in lines[-1], "".join(lines)
    sent = 0
    while p.poll() is None:  # from the report line until the process is gone
        p.send_signal(signal.SIGINT)
        sent += 1
        time.sleep(0.005)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 0, (sent, "".join(lines) + out)
    assert "Traceback" not in out
    assert not processes_with(run_id)


def test_the_report_counts_what_the_recorder_wrote_not_its_last_live_stats(tmp_path):
    """The recorder's final stats can reach the launcher after the report; its counts file cannot."""
    import json

    from swim_flow.dataflow import load
    from swim_flow.launcher import Launcher, RunOptions

    rec = tmp_path / "pp.rrd"
    launcher = Launcher(load(ROOT / "dataflows/examples/pingpong.yaml"), RunOptions(record=str(rec), run_id="r-1"))
    launcher.recorder_counts = {"ping/out": 24}  # the last live stats, one message behind
    launcher._read_final_counts()
    assert launcher.recorder_counts == {"ping/out": 24}  # no file (recorder killed): they stand
    counts_file = tmp_path / "pp.rrd.counts.json"
    counts_file.write_text(json.dumps({"run_id": "r-0", "counts": {"ping/out": 3}}))
    launcher._read_final_counts()
    assert launcher.recorder_counts == {"ping/out": 24}  # an earlier run's file is not this run's
    counts_file.write_text("[1, 2]")
    launcher._read_final_counts()
    assert launcher.recorder_counts == {"ping/out": 24}  # not a counts file
    counts_file.write_text(json.dumps({"run_id": "r-1", "counts": {"ping/out": 25}}))
    launcher._read_final_counts()
    assert launcher.recorder_counts == {"ping/out": 25}


@pytest.mark.parametrize("case", ["finished", "killed", "incomplete"])
def test_a_recording_the_recorder_did_not_finish_is_said_and_marked(tmp_path, capsys, case):
    """A recorder killed (or past its backstop) leaves a file without its footer and maybe its last
    messages: the summary marks it ``complete: false`` and the report says so, even when quiet."""
    import json

    from swim_flow.dataflow import load
    from swim_flow.launcher import Launcher, RunOptions

    rec = tmp_path / "pp.rrd"
    launcher = Launcher(load(ROOT / "dataflows/examples/pingpong.yaml"),
                        RunOptions(record=str(rec), run_id="r-1", quiet=True, summary=str(tmp_path / "s.json")))
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)" if case == "killed" else "pass"])
    if case == "killed":
        child.kill()  # what the launcher does to a recorder still there after 10 s
    child.wait()
    launcher.recorder = child
    counts = {"run_id": "r-1", "counts": {"ping/out": 25}}
    if case == "incomplete":
        counts["incomplete"] = True
    (tmp_path / "pp.rrd.counts.json").write_text(json.dumps(counts))
    launcher._read_final_counts()
    launcher._report()
    summary = json.loads((tmp_path / "s.json").read_text())["recording"]
    said = capsys.readouterr()
    if case == "finished":
        assert summary["complete"] is True and "WARNING" not in said.out + said.err
    else:
        assert summary["complete"] is False
        code = -9 if case == "killed" else 0
        assert f"WARNING: the recorder did not finish (exit code {code})" in said.out + said.err
