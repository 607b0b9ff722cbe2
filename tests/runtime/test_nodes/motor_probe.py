"""Test node standing in for a motor driver: logs what it receives and what it would do.

Each line goes to `log` at once (flushed and fsynced), so a test can read it even if the
process is killed afterwards: ``started``, ``command <n>`` (first one only), ``UPSTREAM_FAILED
<node>``, ``STOP``, and ``zero-torque (<why>)`` whenever it would zero the motor's torque.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    log: str = param("", "file to append the events to")


SPEC = NodeSpec(description="records what a motor node would do", params=Params,
                inputs={"cmd": Port("torque commands")})


def _write(path: str, line: str) -> None:
    with open(path, "a") as fh:
        fh.write(line + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def run(node, params: Params) -> None:
    _write(params.log, "started")
    commands = 0
    for event in node:
        if event.type == "INPUT":
            commands += 1
            if commands == 1:
                _write(params.log, f"command {commands}")
        elif event.type == "UPSTREAM_FAILED":
            _write(params.log, f"UPSTREAM_FAILED {event.upstream}")
            _write(params.log, f"zero-torque (upstream {event.upstream} failed)")
        elif event.type == "STOP":
            _write(params.log, "STOP")
            _write(params.log, "zero-torque (stop)")
