"""Echo / transform: republishes every input message, optionally inverting images."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    mode: str = param("echo", "echo: forward unchanged; invert: 255 - pixel for images", choices=("echo", "invert"))


SPEC = NodeSpec(
    description="Forwards messages from input `in` to output `out` (any type), optionally transformed.",
    params=Params,
    inputs={"in": Port("messages to forward")},
    outputs={"out": Port("the forwarded messages")},
)


def run(node, params: Params) -> None:
    from swim_flow.messages import Image

    for event in node:
        if event.type == "INPUT" and event.id == "in":
            value = event.value
            if params.mode == "invert" and isinstance(value, Image):
                value = Image(255 - value.data, encoding=value.encoding)
            node.send_output("out", value, sim_time=event.header.sim_time)
        elif event.type in ("UPSTREAM_RESTARTED", "UPSTREAM_FAILED"):
            node.logger.warning("upstream %s: %s", event.upstream, event.type)
