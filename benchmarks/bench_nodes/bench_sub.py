"""Benchmark subscriber node: latency = receive wall time - header send time, written as JSON."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Image


@dataclass
class Params:
    count: int = param(100, "frames to wait for", ge=1)
    out: str = param("", "where to write the JSON result")


SPEC = NodeSpec(description="benchmark frame subscriber", params=Params, inputs={"frame": Port(types=(Image,))})


def run(node, params: Params) -> None:
    import json
    import time

    lat, lat_cb, t_first, t_last = [], [], None, None
    for event in node:
        if event.type == "INPUT":
            now = time.time_ns()
            lat.append((now - event.header.stamp_ns) / 1e6)
            lat_cb.append((event.recv_ns - event.header.stamp_ns) / 1e6)
            t_first = t_first or time.monotonic()
            t_last = time.monotonic()
            if len(lat) >= params.count:
                break
        elif event.type == "INPUT_CLOSED":
            break
    with open(params.out, "w") as fh:
        json.dump({"lat_ms": lat, "lat_transport_ms": lat_cb, "duration_s": (t_last or 0) - (t_first or 0)}, fh)
