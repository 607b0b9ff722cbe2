"""Benchmark twin node: the twin rig with a frame-id marker stamped into every rendered frame.

For ``benchmarks/twin.py``'s frame-age figure only. A real camera does not say when it captured a
frame, so the benchmark cannot learn a frame's age from the stream itself; this node renders
through the unchanged ``TwinRig`` but (1) stamps the render's number as a row of black/white
8x8 blocks into the top-left corner of the image (aligned with JPEG's blocks, so it survives
compression exactly), (2) notes the wall time the frame's physics state was copied, and (3) the
wall time each frame was handed to the MJPEG server and when it was on the stream (after JPEG
encoding). A consumer decodes the marker and so knows which render it got. On STOP it writes
``out`` (JSON): ``renders`` [[id, t_state], ...] and ``published`` [[seq, id, t_publish_call,
t_on_stream], ...] (time.time(), s).
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, param

BLOCK = 8
ID_BITS = 20
GUARD_HEAD, GUARD_TAIL = (1, 0), (0, 1)
MARKER_BLOCKS = len(GUARD_HEAD) + ID_BITS + len(GUARD_TAIL)


def marker_stamp(img, ident: int) -> None:
    """Write ``ident`` (20 bits) with guard blocks into the top-left row of 8x8 blocks of ``img``."""
    bits = list(GUARD_HEAD) + [(ident >> i) & 1 for i in range(ID_BITS)] + list(GUARD_TAIL)
    for j, b in enumerate(bits):
        img[:BLOCK, j * BLOCK:(j + 1) * BLOCK] = 255 if b else 0


def marker_read(img) -> int | None:
    """The id stamped by ``marker_stamp`` (block centres thresholded), or None if the guards are wrong."""
    bits = []
    for j in range(MARKER_BLOCKS):
        c = img[2:BLOCK - 2, j * BLOCK + 2:(j + 1) * BLOCK - 2]
        bits.append(1 if float(c.mean()) > 127.5 else 0)
    head, tail = tuple(bits[:len(GUARD_HEAD)]), tuple(bits[-len(GUARD_TAIL):])
    if head != GUARD_HEAD or tail != GUARD_TAIL:
        return None
    body = bits[len(GUARD_HEAD):len(GUARD_HEAD) + ID_BITS]
    return sum(b << i for i, b in enumerate(body))


@dataclass
class Params:
    camera_port: int = param(0, "MJPEG port on 127.0.0.1 (0 = a free one)", ge=0, le=65535)
    fps: float = param(0.0, "camera frame rate (0 = the twin config's)", ge=0, le=120)
    out: str = param("", "where to write the render/publish log (JSON)")
    task: str = param("grasping", "first trial's task", choices=("packing", "reaching", "grasping"))
    index: int = param(0, "first trial's test condition index", ge=0)


SPEC = NodeSpec(description="benchmark twin: TwinRig with a frame-id marker and a render/publish log",
                params=Params, outputs={})


def run(node, params: Params) -> None:
    import json
    import threading
    import time

    import can

    import swim_twin.rig as rigmod
    from spirob.sampling import get_condition
    from swim_twin.config import load

    renders: list[list[float]] = []
    published: list[list[float]] = []
    last_state = [0.0]
    counter = [0]
    lock = threading.Lock()

    class MarkedCamera(rigmod.TwinCamera):
        def render(self, data):
            img = super().render(data)
            counter[0] += 1
            marker_stamp(img, counter[0])
            renders.append([counter[0], last_state[0]])
            return img

    rigmod.TwinCamera = MarkedCamera  # this process only
    bus = can.Bus(interface="virtual", channel=f"bench-age-{id(node)}")
    rig = rigmod.TwinRig(load(), bus, camera_port=params.camera_port, fps=params.fps or None)
    plain_copy, plain_publish = rig.plant.copy_state, rig.stream.publish

    def copy_state(data) -> None:
        last_state[0] = time.time()
        plain_copy(data)

    def publish(rgb) -> int:
        t0 = time.time()
        seq = plain_publish(rgb)
        t1 = time.time()
        with lock:
            published.append([seq, marker_read(rgb), t0, t1])
        return seq

    rig.plant.copy_state = copy_state
    rig.stream.publish = publish
    try:
        rig.start(get_condition(params.task, "test", params.index))
        node.logger.info("marked twin up: camera %s at %g fps, latency %d frames", rig.camera_url,
                         rig.cam_spec.fps, rig.cam_spec.latency_frames)
        for _ in node:
            if rig.camera_error is not None:
                raise RuntimeError(f"twin camera failed: {rig.camera_error!r}")
    finally:
        stats = rig.stats()
        if params.out:
            with lock:
                log = {"renders": list(renders), "published": list(published), "fps": rig.cam_spec.fps,
                       "latency_frames": rig.cam_spec.latency_frames, "stats": stats}
            with open(params.out, "w") as fh:
                json.dump(log, fh)
        rig.close()
        bus.shutdown()
    node.logger.info("marked twin: %d frames published, plant %s", stats["stream"]["published"], stats["plant"])
