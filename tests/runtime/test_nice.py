"""A node's `nice` is applied to its own process (a control loop can be favoured under load)."""

from __future__ import annotations

from flow_helpers import cli, write_flow

NODE = '''
import os
from dataclasses import dataclass
from swim_flow import NodeSpec, param


@dataclass
class Params:
    out: str = param("", "file to write the niceness to")


SPEC = NodeSpec(description="writes its niceness", params=Params)


def run(node, params):
    open(params.out, "w").write(str(os.nice(0)))
'''


def test_nice_is_applied_to_the_node_process_and_checked(tmp_path):
    (tmp_path / "nicety.py").write_text(NODE)
    base = __import__("os").nice(0)
    flow = write_flow(tmp_path, f"""
        name: nice
        recording: {{enabled: false}}
        nodes:
          - id: polite
            node: {tmp_path}/nicety.py
            nice: 7
            params: {{out: "{tmp_path}/polite.txt"}}
            finishes_run: true
          - id: plain
            node: {tmp_path}/nicety.py
            params: {{out: "{tmp_path}/plain.txt"}}
        """)
    r = cli("run", str(flow), "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    assert int((tmp_path / "polite.txt").read_text()) == min(19, base + 7)
    assert int((tmp_path / "plain.txt").read_text()) == base
    bad = write_flow(tmp_path, "name: x\nnodes:\n  - {id: a, node: echo, nice: 40}\n", name="bad.yaml")
    v = cli("validate", str(bad))
    assert v.returncode == 2 and "nodes[0].nice" in v.stderr, v.stderr
