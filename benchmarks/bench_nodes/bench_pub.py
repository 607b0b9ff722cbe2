"""Benchmark publisher node: 256x256x3 uint8 frames at `rate_hz` (0 = as fast as possible)."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Image


@dataclass
class Params:
    rate_hz: float = param(10.0, "publish rate; 0 = as fast as possible", ge=0)
    count: int = param(100, "frames to send", ge=1)
    size: int = param(256, "frame side in pixels", ge=1)


SPEC = NodeSpec(description="benchmark frame publisher", params=Params, outputs={"frame": Port(types=(Image,))})


def run(node, params: Params) -> None:
    import time

    import numpy as np

    frame = np.random.default_rng(0).integers(0, 255, (params.size, params.size, 3), dtype=np.uint8)
    period = 1.0 / params.rate_hz if params.rate_hz else 0.0
    nxt = time.monotonic()
    for _ in range(params.count):
        if node.next(timeout=0) is not None and node.stop_requested:
            return
        node.send_output("frame", Image(frame))
        if period:
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
