"""Test node: ends its process with ``SystemExit(code)`` after one tick (``code`` 0 = return)."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    code: int = param(0, "exit status to leave with (0 = return normally)", ge=0)


SPEC = NodeSpec(description="exits on purpose", params=Params, inputs={"tick": Port(timer=True)},
                outputs={"out": Port()})


def run(node, params: Params) -> None:
    for event in node:
        if event.type == "INPUT":
            node.send_output("out", [1])
            if params.code:
                raise SystemExit(params.code)
            return
