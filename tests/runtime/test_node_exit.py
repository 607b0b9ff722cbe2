"""How a node process ends: its exit status, its last words, and no abort while samples still arrive.

Node and recorder processes leave through ``os._exit`` after closing (``transport.run_then_exit``), so
what the interpreter would have done at exit - print an uncaught exception or a ``SystemExit``
message, turn ``SystemExit(n)`` into status n - is done there and checked here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from flow_helpers import ROOT, cli, processes_with, write_flow


def test_bad_parameters_exit_1_with_the_message_and_no_traceback():
    cfg = {"run_id": "t-exit", "node_id": "sink", "module": None, "file": str(ROOT / "nodes" / "count_sink.py"),
           "params": {"count": -3}}
    r = subprocess.run([sys.executable, "-m", "swim_flow._node_main"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60, env={**os.environ, "SWIM_FLOW_NODE": json.dumps(cfg)})
    assert r.returncode == 1, r.stderr
    assert "bad parameters:" in r.stderr and "count" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_a_nodes_own_exit_status_reaches_the_launcher(tmp_path, run_id):
    flow = write_flow(tmp_path, """
        name: exiter
        nodes:
          - id: quits
            node: @NODES@/exiter.py
            params: {code: 3}
            inputs: {tick: timer/hz/20}
        """)
    r = cli("run", str(flow), "--no-record", "--run-id", run_id, "--quiet")
    assert r.returncode == 1, r.stderr
    assert "node 'quits' exited with code 3" in r.stderr, r.stderr
    assert not processes_with(run_id)


def test_nodes_stop_cleanly_while_samples_still_pour_in(tmp_path, run_id):
    """The sink finishes after 5 of a 500 Hz stream, so the Zenoh callback thread is mid-delivery
    when every process closes its session; each run must end 0 (it aborted with -6 once)."""
    flow = write_flow(tmp_path, """
        name: flood
        nodes:
          - id: source
            node: frame_source
            params: {width: 8, height: 8, sim_dt: 0.002}
            inputs: {tick: timer/hz/500}
          - id: sink
            node: count_sink
            params: {count: 5}
            inputs: {in: source/frame}
            finishes_run: true
        """)
    for attempt in range(3):
        r = cli("run", str(flow), "--no-record", "--run-id", f"{run_id}-{attempt}", "--quiet")
        assert r.returncode == 0, f"attempt {attempt}: {r.stderr[-2000:]}"
        assert "FATAL" not in r.stderr and "exited with code" not in r.stderr, r.stderr[-2000:]
        assert not processes_with(f"{run_id}-{attempt}")
