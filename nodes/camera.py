"""Camera node: publishes the newest frame of a USB camera, a stream URL or a video file.

A thin loop over ``swim_hardware.camera.FrameGrabber``. Without a ``tick`` input every new frame
is published as it arrives (at most ``max_fps``); with a ``tick`` the newest frame is published
on each tick if it is newer than the last one sent (a camera never repeats a frame).

``frame`` is an ``Image`` (rgb8) whose header stamp is the send time. ``capture`` carries, for the
same header seq, ``[capture_time, age, camera_seq]``: the host wall-clock time the frame was read
from the source (s since the epoch), its age when sent (s) and the source's frame number, so a
consumer can tell how old a frame is (``now - capture_time``) and whether frames were skipped.

A stalled source (no frame for ``stall_timeout_s``) or a lost one (stream closed, device gone)
is logged as an error and raised: the node fails and, with ``restart: never``, the run stops with
exit code 1 (unless STOP arrives within 0.3 s: a source that vanishes because the run is stopping
is the end of the run). A video file without ``loop_file`` ends the node cleanly after its last frame.
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Image, Text


@dataclass
class Params:
    source: str = param("0", "USB device index (\"0\"), stream URL (http://, rtsp://) or video file")
    stall_timeout_s: float = param(0.5, "fail if no new frame arrives for this long (s)", ge=0.05, le=60)
    max_fps: float = param(0.0, "publish at most this many frames per second (0 = as fast as frames come)", ge=0)
    loop_file: bool = param(False, "restart a video file at its end instead of finishing")
    open_timeout_s: float = param(10.0, "give up opening a stream after this long (s; the camera, or the twin, "
                                  "may come up after this node)", ge=0.1, le=120)


SPEC = NodeSpec(
    description="Publishes the newest camera frame (USB index, MJPEG/RTSP URL or video file) and its capture time.",
    params=Params,
    inputs={"tick": Port("optional timer: publish the newest frame on each tick", timer=True)},
    outputs={
        "frame": Port("newest RGB frame (header stamp = send time)", (Image,)),
        "capture": Port("[capture_time (s, epoch), age at send (s), camera_seq] for the frame of the same seq",
                        (Array,)),
        "status": Port("camera events: opened, errors, end of file", (Text,)),
    },
)


def run(node, params: Params) -> None:
    import time

    from swim_hardware.camera import CameraError, CameraOpenError, FrameGrabber, SourceEnded

    try:
        grabber = FrameGrabber(params.source, stall_timeout_s=params.stall_timeout_s, loop_file=params.loop_file,
                               open_timeout_s=params.open_timeout_s)
    except CameraOpenError as exc:
        node.logger.error("%s", exc)
        node.send_output("status", Text(str(exc), level="ERROR"))
        raise
    node.logger.info("opened %s (%s, %dx%d)", params.source, grabber.kind, grabber.width, grabber.height)
    node.send_output("status", Text(f"opened {params.source} ({grabber.kind}, {grabber.width}x{grabber.height})"))
    ticked = "tick" in node.stats_in  # the connected inputs
    min_gap = 1.0 / params.max_fps if params.max_fps > 0 else 0.0
    last_seq, last_send = 0, -1e9

    def stopping(ev) -> bool:
        return (ev is None and node.stop_requested) or (ev is not None and ev.type == "STOP")

    try:
        while True:
            ev = node.next(timeout=0.02 if ticked else 0)
            if stopping(ev):
                break
            if ticked:  # latest() raises on a stalled / lost source between ticks too
                frame = grabber.latest()
                due = ev is not None and ev.type == "INPUT" and ev.id == "tick"
            else:
                frame = grabber.read(timeout=0.05, newer_than=last_seq)
                due = frame is not None
            if not due or frame is None or frame.seq <= last_seq:
                continue
            wait = min_gap - (time.monotonic() - last_send)
            if wait > 0:
                if ticked:
                    continue  # this tick comes too early for max_fps
                ev = node.next(timeout=wait)  # throttle, still answering STOP
                if stopping(ev):
                    break
                frame = grabber.latest() or frame
            now = time.time()
            node.send_output("frame", Image(frame.rgb))
            node.send_output("capture", Array([frame.capture_time, now - frame.capture_time, float(frame.seq)],
                                              names=["capture_time", "age", "camera_seq"], units=["s", "s", "1"],
                                              kind="camera_capture"))
            last_seq, last_send = frame.seq, time.monotonic()
    except SourceEnded as exc:
        node.logger.info("%s after %d frames", exc, last_seq)
        node.send_output("status", Text(f"{exc} after {last_seq} frames"))
    except CameraError as exc:
        # the run may be stopping and the camera (a twin in the same run) already gone: that is
        # the end of the run, not a camera failure
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            if stopping(node.next(timeout=max(0.0, deadline - time.monotonic()))):
                node.logger.info("camera gone while the run stops (%s)", exc)
                return
        node.logger.error("%s", exc)
        node.send_output("status", Text(str(exc), level="ERROR"))
        raise
    finally:
        grabber.close(join_s=1.0)
