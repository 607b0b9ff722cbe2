"""Several hosts on loopback: two `swim-flow run` processes share one run over an endpoint.

Failure cases: the other host's launcher is SIGKILLed (both directions) or its link goes silent
(every process of that host SIGSTOPped: nothing arrives any more, no connection is closed, as when
a cable is pulled); a remote node restarts (which must not stop this host); two runs on one
endpoint. A "motor" test node on the surviving host logs what it received and what it did.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from swim_flow import rrd
from swim_flow.transport import free_port

from flow_helpers import ROOT, load_summary, processes_with, write_flow

LEASE_S = 1.0  # the flows' zenoh.lease_s: a silent link is closed after this

CROSSED = """
    name: hosts
    zenoh: {{lease_s: {lease}}}
    stop: {{grace_s: 1.0}}
    recording: {{enabled: false}}
    nodes:
      - id: src_a
        node: frame_source
        params: {{width: 8, height: 8, square: 2}}
        inputs: {{tick: timer/hz/20}}
      - id: motor_a
        node: @NODES@/motor_probe.py
        params: {{log: "{tmp}/motor_a.log"}}
        inputs: {{cmd: src_b/frame}}
      - id: src_b
        node: frame_source
        params: {{width: 8, height: 8, square: 2}}
        inputs: {{tick: timer/hz/20}}
      - id: motor_b
        node: @NODES@/motor_probe.py
        params: {{log: "{tmp}/motor_b.log"}}
        inputs: {{cmd: src_a/frame}}
    """


class Host:
    """One launcher standing for one host; its output is read line by line, with arrival times."""

    def __init__(self, name: str, run_id: str, args: list[str]) -> None:
        self.name = name
        self.marker = f"SWIM_TEST_HOST={run_id}-{name}\0"
        env = {**os.environ, "SWIM_TEST_HOST": f"{run_id}-{name}"}
        self.p = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", "--run-id", run_id, *args],
                                  cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def wait_line(self, text: str, timeout: float) -> float:
        """Arrival time of the first line containing ``text``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if text in line:
                    return t
            if self.p.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.01)
        raise AssertionError(f"{self.name}: no line with {text!r} in {timeout} s:\n{self.output()}")

    def output(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def pids(self) -> list[int]:
        return processes_with(self.marker)

    def finish(self, timeout: float = 30) -> int:
        rc = self.p.wait(timeout)
        self._reader.join(5)
        return rc

    def kill_all(self) -> None:
        for pid in self.pids():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _wait(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _crossed_hosts(tmp_path: Path, run_id: str) -> tuple[Host, Host]:
    """Host A (listens) runs src_a + motor_a, host B (connects) src_b + motor_b; commands cross."""
    flow = write_flow(tmp_path, CROSSED.format(tmp=tmp_path, lease=LEASE_S))
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = Host("hostA", run_id, [str(flow), "--nodes", "src_a,motor_a", "--listen", ep,
                               "--summary", str(tmp_path / "a.json")])
    b = Host("hostB", run_id, [str(flow), "--nodes", "src_b,motor_b", "--connect", ep,
                               "--summary", str(tmp_path / "b.json")])
    for name in ("motor_a", "motor_b"):  # commands flow both ways
        log = tmp_path / f"{name}.log"
        _wait(lambda: log.exists() and "command 1" in log.read_text(), 60, f"{name}'s first command")
    return a, b


def _check_survivor(tmp_path: Path, survivor: Host, motor: str, lost_src: str) -> None:
    assert survivor.finish() == 1, survivor.output()
    log = (tmp_path / f"{motor}.log").read_text().splitlines()
    # the consumer of the lost node heard of it first, then the stop; it zeroed the torque for both
    assert log[-4:] == [f"UPSTREAM_FAILED {lost_src}", f"zero-torque (upstream {lost_src} failed)",
                        "STOP", "zero-torque (stop)"], log
    summary = load_summary(tmp_path / ("a.json" if motor == "motor_a" else "b.json"))
    assert summary["exit_code"] == 1 and summary["stop_reason"].startswith("lost host")


@pytest.mark.parametrize("victim", ["hostA", "hostB"], ids=["kill-listening-host", "kill-connecting-host"])
def test_sigkilled_host_is_reported_and_the_survivor_zeroes_torque(tmp_path, run_id, victim):
    a, b = _crossed_hosts(tmp_path, run_id)
    dead, alive = (a, b) if victim == "hostA" else (b, a)
    motor, lost_src = ("motor_b", "src_a") if victim == "hostA" else ("motor_a", "src_b")
    try:
        t0 = time.monotonic()
        dead.p.kill()
        t = alive.wait_line("ERROR: lost host", 10)
        print(f"\n{victim} SIGKILLed: reported after {t - t0:.3f} s")
        assert t - t0 < 2.0  # docs/runtime.md: a killed host is reported within a fraction of a second
        gone = "motor_a, src_a" if victim == "hostA" else "motor_b, src_b"
        assert f"with nodes {gone};" in alive.output()
        _check_survivor(tmp_path, alive, motor, lost_src)
        _wait(lambda: not processes_with(run_id), 10, "the killed host's nodes to go (PR_SET_PDEATHSIG)")
    finally:
        a.kill_all()
        b.kill_all()


def test_silent_link_is_reported_within_the_lease(tmp_path, run_id):
    """Host B freezes (SIGSTOP of all its processes): its connections stay open but carry nothing,
    as when the link drops; host A must notice within the lease and stop."""
    a, b = _crossed_hosts(tmp_path, run_id)
    try:
        pids = b.pids()
        assert len(pids) == 3, pids  # launcher + 2 nodes
        t0 = time.monotonic()
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        t = a.wait_line("ERROR: lost host", 10)
        print(f"\nlink silent: reported after {t - t0:.3f} s (lease {LEASE_S} s)")
        assert t - t0 < LEASE_S + 1.5
        _check_survivor(tmp_path, a, "motor_a", "src_b")
    finally:
        b.kill_all()
        a.kill_all()
    _wait(lambda: not processes_with(run_id), 10, "no process of the run left")


def test_remote_restart_does_not_stop_the_other_host_and_its_recording_is_complete(tmp_path, run_id):
    """B's node crashes and restarts (on-failure); A, which records, goes on, and A's recording has
    every message B published, across both incarnations. The restarted node runs for 2.5 s, longer
    than the settle time (2 s) after which an unexplained vanish would stop A."""
    marker = tmp_path / "failed-once"
    flow = write_flow(tmp_path, f"""
        name: remote-restart
        nodes:
          - id: flaky
            node: @NODES@/crasher.py
            params: {{fail_after: 2, marker: "{marker}", total: 50}}
            inputs: {{tick: timer/hz/20}}
            restart: {{policy: on-failure, max_restarts: 2, backoff_s: 0.1}}
          - id: sink
            node: count_sink
            inputs: {{in: flaky/out}}
            finishes_run: true
        """)
    ep, rec = f"tcp/127.0.0.1:{free_port()}", tmp_path / "a.rrd"
    a = Host("hostA", run_id, [str(flow), "--nodes", "sink", "--listen", ep, "--record", str(rec),
                               "--summary", str(tmp_path / "a.json")])
    b = Host("hostB", run_id, [str(flow), "--nodes", "flaky", "--connect", ep, "--no-record",
                               "--summary", str(tmp_path / "b.json")])
    try:
        assert b.finish(60) == 0, b.output()
        assert a.finish(60) == 0, a.output()
    finally:
        a.kill_all()
        b.kill_all()
    assert "restarting in 0.10 s" in b.output() and marker.exists()
    assert "[sink] WARNING sink: UPSTREAM_RESTARTED from flaky on in" in a.output()
    assert "ERROR" not in a.output()
    sa, sb = load_summary(tmp_path / "a.json"), load_summary(tmp_path / "b.json")
    assert sa["stop_reason"].startswith("finishing nodes done") and sb["nodes"]["flaky"]["restarts"] == 1
    published = {"flaky/out": sb["nodes"]["flaky"]["out"]["out"],
                 **{f"sink/{o}": c for o, c in sa["nodes"]["sink"]["out"].items()}}
    assert published["flaky/out"] == 2 + 50 == sa["nodes"]["sink"]["in"]["in"]
    assert rrd.topic_counts(rec) == published  # the file
    assert sa["recording"]["counts"] == published  # and the recorder's own counts (the summary)
    assert not processes_with(run_id)


def test_two_runs_on_one_endpoint_do_not_see_each_other(tmp_path):
    """Two whole runs with different ids meet at one endpoint: the short one's messages, stop and
    departure reach nothing of the long one."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    runs = {}
    for name, count, where in (("short", 10, "--listen"), ("long", 30, "--connect")):
        rid = f"iso-{name}-{os.getpid()}"
        runs[name] = (rid, tmp_path / f"{name}.rrd", tmp_path / f"{name}.json", Host(name, rid, [
            "dataflows/examples/pingpong.yaml", where, ep, "--set", f"sink.count={count}", "--quiet",
            "--record", str(tmp_path / f"{name}.rrd"), "--summary", str(tmp_path / f"{name}.json")]))
    try:
        for name, (_, _, _, host) in runs.items():
            assert host.finish(90) == 0, host.output()
    finally:
        for *_, host in runs.values():
            host.kill_all()
    for name, count in (("short", 10), ("long", 30)):
        rid, rec, summ, _ = runs[name]
        s = load_summary(summ)
        assert s["stop_reason"].startswith("finishing nodes done"), s  # not stopped by the other run
        assert s["nodes"]["sink"]["in"]["in"] == count
        sent = {f"{n}/{o}": c for n, st in s["nodes"].items() for o, c in st["out"].items()}
        assert rrd.topic_counts(rec) == sent  # nothing of the other run was recorded
        assert not processes_with(rid)
