"""Benchmark sink for the camera node: which twin render each frame is, and when it was captured.

For ``benchmarks/twin.py``'s frame-age figure. Takes the camera node's ``frame`` and ``capture``
outputs (the same header seq), reads the render id that ``marked_twin`` stamped into the frame,
and on STOP (or when its inputs close) writes ``out`` (JSON): ``rows`` [[seq, render_id,
capture_time, age_at_send, camera_seq, frame_stamp, frame_recv], ...] (times time.time(), s).
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Image


@dataclass
class Params:
    out: str = param("", "where to write the rows (JSON)")


SPEC = NodeSpec(description="benchmark sink: frame render id + capture time per camera frame", params=Params,
                inputs={"frame": Port("camera frames", (Image,)), "capture": Port("camera capture info", (Array,))})


def _marker_reader():
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_bench_marked_twin", Path(__file__).with_name("marked_twin.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass looks itself up there
    spec.loader.exec_module(mod)
    return mod.marker_read


def run(node, params: Params) -> None:
    import json

    read = _marker_reader()
    frames: dict[int, list] = {}
    captures: dict[int, list] = {}
    closed = 0
    for event in node:
        if event.type == "INPUT" and event.id == "frame":
            frames[event.header.seq] = [read(event.value.data), event.header.stamp_ns / 1e9, event.recv_ns / 1e9]
        elif event.type == "INPUT" and event.id == "capture":
            captures[event.header.seq] = [float(v) for v in event.value.data]
        elif event.type == "INPUT_CLOSED":
            closed += 1
            if closed == 2:
                break
    rows = []
    for seq in sorted(set(frames) & set(captures)):
        rid, stamp, recv = frames[seq]
        cap_t, age, cam_seq = captures[seq]
        rows.append([seq, rid, cap_t, age, cam_seq, stamp, recv])
    if params.out:
        with open(params.out, "w") as fh:
            json.dump({"rows": rows, "frames": len(frames), "captures": len(captures)}, fh)
