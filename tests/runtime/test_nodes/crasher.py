"""Test node: forwards ticks as counts and raises after `fail_after` of them.

With `marker` set, it only fails while the marker file does not exist (it creates it first),
so the restarted incarnation succeeds: that exercises restart-on-failure.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    fail_after: int = param(3, "raise after this many ticks", ge=1)
    marker: str = param("", "fail only if this file does not exist yet (created before failing)")
    total: int = param(0, "finish cleanly after this many ticks (0 = never)", ge=0)


SPEC = NodeSpec(description="raises on purpose", params=Params,
                inputs={"tick": Port(timer=True)}, outputs={"out": Port()})


def run(node, params: Params) -> None:
    n = 0
    for event in node:
        if event.type != "INPUT":
            continue
        n += 1
        node.send_output("out", [n])
        if n >= params.fail_after and (not params.marker or not os.path.exists(params.marker)):
            if params.marker:
                open(params.marker, "w").close()
            raise RuntimeError(f"deliberate failure after {n} ticks")
        if params.total and n >= params.total:
            return
