"""Test node: accepts only Array messages and finishes after `count` of them."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array


@dataclass
class Params:
    count: int = param(5, "finish after this many", ge=1)


SPEC = NodeSpec(description="typed sink", params=Params,
                inputs={"in": Port("arrays only", (Array,))}, outputs={"got": Port()})


def run(node, params: Params) -> None:
    n = 0
    for event in node:
        if event.type == "INPUT":
            n += 1
            node.send_output("got", event.value)
            if n >= params.count:
                node.logger.info("typed sink got %d arrays", n)
                return
