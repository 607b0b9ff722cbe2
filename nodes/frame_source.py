"""Timer-driven source of synthetic numpy frames (a moving bright square on a gradient).

Besides the frame it publishes the per-channel mean (a vector) and the square's centre (a 2-D
point in normalised image coordinates), so a run exercises images, series and points.
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Image, Points2D


@dataclass
class Params:
    width: int = param(64, "frame width in pixels", ge=1, le=8192)
    height: int = param(48, "frame height in pixels", ge=1, le=8192)
    count: int = param(0, "stop after this many frames (0 = run until stopped)", ge=0)
    square: int = param(8, "side of the moving square in pixels", ge=1)
    sim_dt: float = param(0.0, "if > 0, stamp frame n with sim_time n * sim_dt (seconds)", ge=0)


SPEC = NodeSpec(
    description="Publishes HxWx3 uint8 frames on every tick (plus their mean and a marker point).",
    params=Params,
    inputs={"tick": Port("drives the frame rate, e.g. timer/hz/20", timer=True, optional=False)},
    outputs={
        "frame": Port("synthetic RGB frame", (Image,)),
        "mean": Port("per-channel mean intensity [r, g, b]", (Array,)),
        "marker": Port("centre of the square, normalised [0,1]^2", (Points2D,)),
    },
)


def run(node, params: Params) -> None:
    import numpy as np

    h, w, s = params.height, params.width, params.square
    base = np.zeros((h, w, 3), np.uint8)
    base[..., 0] = np.linspace(0, 255, w, dtype=np.uint8)[None, :]
    base[..., 2] = np.linspace(0, 255, h, dtype=np.uint8)[:, None]
    sent = 0
    for event in node:
        if event.type != "INPUT":
            continue
        x = (sent * 3) % max(1, w - s)
        y = (sent * 2) % max(1, h - s)
        frame = base.copy()
        frame[y:y + s, x:x + s] = 255
        sim = sent * params.sim_dt if params.sim_dt > 0 else None
        node.send_output("frame", Image(frame), sim_time=sim)
        node.send_output("mean", Array(frame.reshape(-1, 3).mean(axis=0), names=["r", "g", "b"], units="intensity"),
                         sim_time=sim)
        node.send_output("marker", Points2D(np.array([[(x + s / 2) / w, (y + s / 2) / h]]), frame="normalised",
                                            labels=["square"]), sim_time=sim)
        sent += 1
        if params.count and sent >= params.count:
            node.logger.info("sent %d frames, finishing", sent)
            return
