"""Counting sink: counts messages and finishes (ends the run if `finishes_run`) after N."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    count: int = param(0, "finish after this many messages on `in` (0 = never)", ge=0)


SPEC = NodeSpec(
    description="Counts messages on `in`, publishes the running count, finishes after `count` messages.",
    params=Params,
    inputs={"in": Port("messages to count")},
    outputs={"count": Port("running count", ()), "status": Port("text events (upstream restarts, done)", ())},
)


def run(node, params: Params) -> None:
    from swim_flow.messages import Array, Text

    n = 0
    for event in node:
        if event.type == "INPUT":
            n += 1
            node.send_output("count", Array([n], names=["received"]))
            if params.count and n >= params.count:
                node.send_output("status", Text(f"received {n} messages, done"))
                node.logger.info("received %d messages, finishing", n)
                return
        elif event.type in ("UPSTREAM_RESTARTED", "UPSTREAM_FAILED", "INPUT_CLOSED"):
            text = f"{event.type.value} from {event.upstream} on {event.id}"
            node.logger.warning(text)
            node.send_output("status", Text(text, level="WARN"))
    node.logger.info("stopped after %d messages", n)
