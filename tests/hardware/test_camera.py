"""The host camera: FrameGrabber over real cv2.VideoCapture sources, and the `camera` node in real
`swim-flow run`s reading an MJPEG stream served from this process (frames arrive; a stalled or
dead stream ends the run with a clear error within about a second; bad sources say what is wrong).
"""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from swim_hardware.camera import (CameraLost, CameraOpenError, CameraStalled, FrameGrabber, SourceEnded, classify)
from swim_twin.mjpeg import MjpegServer

ROOT = Path(__file__).resolve().parents[2]


class Publisher:
    """Publishes numbered 640x480 frames (grey level = frame number mod 200) at a steady rate."""

    def __init__(self, server: MjpegServer, fps: float = 30.0) -> None:
        self.server, self.period = server, 1.0 / fps
        self.sent, self.last_publish = 0, 0.0
        self.paused = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        nxt = time.monotonic()
        while not self._stop.is_set():
            if not self.paused.is_set():
                try:
                    self.server.publish(np.full((480, 640, 3), 20 + self.sent % 200, np.uint8))
                except RuntimeError:  # closed server: a dead camera
                    return
                self.sent += 1
                self.last_publish = time.monotonic()
            nxt += self.period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def pause(self) -> float:
        """Stop sending (the stream stalls); returns when the last frame went out (monotonic)."""
        self.paused.set()
        time.sleep(self.period * 1.5)
        return self.last_publish

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)


@pytest.fixture
def stream():
    srv = MjpegServer()
    pub = Publisher(srv)
    yield srv, pub
    pub.stop()
    srv.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----- FrameGrabber ---------------------------------------------------------------------------
def test_grabber_hands_out_the_newest_frame_only(stream):
    srv, pub = stream
    with FrameGrabber(srv.url, stall_timeout_s=0.5) as g:
        f1 = g.read(timeout=5)
        assert f1.rgb.shape == (480, 640, 3) and f1.rgb.dtype == np.uint8 and g.status == "streaming"
        time.sleep(0.5)  # a slow consumer: ~15 frames arrive meanwhile
        f2 = g.read(newer_than=f1.seq, timeout=1)
        assert f2.seq >= f1.seq + 10  # frames in between were replaced, not queued
        sent = pub.sent
        assert time.time() - f2.capture_time < 0.2
        recent = [20 + (sent - 1 - k) % 200 for k in range(3)]  # the publisher may have moved on
        assert min(abs(int(f2.rgb[240, 320, 0]) - g) for g in recent) <= 3, (f2.rgb[240, 320], recent)


def test_grabber_reports_a_stall_within_the_timeout_then_a_lost_stream(stream):
    srv, pub = stream
    with FrameGrabber(srv.url, stall_timeout_s=0.5) as g:
        f = g.read(timeout=5)
        t_last = pub.pause()
        with pytest.raises(CameraStalled, match=r"stalled: no new frame for 0\.\d+ s \(stall_timeout_s=0\.5\)") as ei:
            while True:
                f = g.read(newer_than=f.seq)
        took = time.monotonic() - t_last
        assert not isinstance(ei.value, CameraLost) and 0.45 < took < 0.8, took
        assert g.status == "stalled" and srv.url in str(ei.value)
        pub.paused.clear()
        time.sleep(0.3)  # a stall is a state, not a latch: the stream recovers
        assert g.status == "streaming"
        f = g.read(newer_than=f.seq, timeout=1)
        t_dead = time.monotonic()
        srv.close()
        with pytest.raises(CameraLost, match="lost: the stream ended or its connection dropped"):
            while True:
                f = g.read(newer_than=f.seq)
        assert time.monotonic() - t_dead < 1.0


def test_video_file_sources_end_or_loop(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (64, 48))
    for i in range(12):
        w.write(np.full((48, 64, 3), 10 * i, np.uint8))
    w.release()
    with FrameGrabber(str(path)) as g:
        assert g.kind == "file" and (g.width, g.height) == (64, 48) and g.source_fps == 60.0
        seq = 0
        with pytest.raises(SourceEnded, match="end of the video file"):
            while True:
                seq = g.read(newer_than=seq, timeout=2).seq
        assert seq == 12 and g.status == "ended"
    with FrameGrabber(str(path), loop_file=True) as g:
        seq, t0 = 0, time.monotonic()
        while seq < 30:
            seq = g.read(newer_than=seq, timeout=2).seq
        assert time.monotonic() - t0 > 0.35  # paced at the file's 60 fps, like a camera


@pytest.mark.parametrize("source, message", [
    ("", "expected a device index"),
    ("ftp://host/cam", "unsupported URL scheme 'ftp'"),
    ("/no/such/clip.mp4", "no such video file"),
    ("97", "USB camera index 97 could not be opened"),
])
def test_bad_sources_say_what_is_wrong(source, message):
    with pytest.raises(CameraOpenError, match=message) as ei:
        FrameGrabber(source)
    assert repr(source) in str(ei.value)


def test_unreachable_and_wrong_streams_say_why(tmp_path):
    port = _free_port()
    t0 = time.monotonic()
    with pytest.raises(CameraOpenError, match=rf"connection refused by 127.0.0.1:{port} .*\(tried for 1 s\)"):
        FrameGrabber(f"http://127.0.0.1:{port}/stream.mjpg", open_timeout_s=1)  # retried: a booting camera
    assert 0.9 < time.monotonic() - t0 < 2.0
    with MjpegServer() as srv:  # a server, but the wrong path: no retrying
        t0 = time.monotonic()
        with pytest.raises(CameraOpenError, match="answered HTTP 404"):
            FrameGrabber(f"http://127.0.0.1:{srv.port}/nothing", open_timeout_s=5)
        assert time.monotonic() - t0 < 1.5
    not_video = tmp_path / "notes.txt"
    not_video.write_text("not a video")
    with pytest.raises(CameraOpenError, match="could not be opened as a video"):
        FrameGrabber(str(not_video))
    assert classify("0") == ("usb", 0) and classify("rtsp://cam/1")[0] == "stream"


# ----- the camera node in real runs -----------------------------------------------------------
SINK = '''
"""Test sink: checks camera frames against their capture records, then finishes."""
from dataclasses import dataclass
from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Image


@dataclass
class Params:
    count: int = param(20, "finish after this many frame+capture pairs", ge=1)


SPEC = NodeSpec(description="camera check sink", params=Params,
                inputs={"frame": Port("frames", (Image,)), "capture": Port("capture records", (Array,))},
                outputs={})


def run(node, params):
    import time
    frames, caps = {}, {}
    for ev in node:
        if ev.type != "INPUT":
            continue
        if ev.id == "frame":
            frames[ev.header.seq] = (ev.value.data.shape, ev.header.stamp_ns / 1e9, time.time())
        else:
            caps[ev.header.seq] = [float(v) for v in ev.value.data]
        both = sorted(set(frames) & set(caps))
        if len(both) >= params.count:
            shapes = {frames[s][0] for s in both}
            ages = [caps[s][1] for s in both]
            delay = max(frames[s][2] - caps[s][0] for s in both)  # capture -> received here
            stamp_ok = all(frames[s][1] >= caps[s][0] for s in both)
            cam_seqs = [caps[s][2] for s in both]
            node.logger.info("CHECK pairs=%d shapes=%s max_age=%.4f max_delay=%.4f stamp_after_capture=%s "
                             "camera_seq_increasing=%s", len(both), sorted(shapes), max(ages), delay, stamp_ok,
                             all(b > a for a, b in zip(cam_seqs, cam_seqs[1:])))
            return
'''


def _flow(tmp_path: Path, source: str, extra: str = "", sink: bool = True) -> Path:
    (tmp_path / "cam_sink.py").write_text(SINK)
    sink_node = (f"""
  - id: sink
    node: {tmp_path / 'cam_sink.py'}
    params: {{count: 20}}
    inputs: {{frame: cam/frame, capture: cam/capture}}
    finishes_run: true""" if sink else f"""
  - id: sink
    node: count_sink
    inputs: {{in: cam/frame}}""")
    p = tmp_path / "flow.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: camera-test
        nodes:
          - id: cam
            node: camera
            params: {{source: "{source}", stall_timeout_s: 0.5{extra}}}""") + sink_node + "\n")
    return p


def _run(flow: Path, *extra: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swim_flow.cli", "run", str(flow), "--no-record", "--quiet", *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_camera_node_publishes_stream_frames_with_their_capture_time(tmp_path, stream):
    srv, _ = stream
    r = _run(_flow(tmp_path, srv.url))
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stderr.splitlines() if "CHECK" in ln)
    assert "pairs=20 shapes=[(480, 640, 3)]" in line and "stamp_after_capture=True" in line
    assert "camera_seq_increasing=True" in line
    fields = dict(kv.split("=") for kv in line.split("CHECK ")[1].split() if "=" in kv)
    assert float(fields["max_age"]) < 0.1 and float(fields["max_delay"]) < 0.25, line
    assert srv.clients_total >= 1


def _watch(proc: subprocess.Popen) -> list[tuple[float, str]]:
    lines: list[tuple[float, str]] = []

    def read() -> None:
        for ln in proc.stderr:
            lines.append((time.monotonic(), ln.rstrip()))

    threading.Thread(target=read, daemon=True).start()
    return lines


@pytest.mark.parametrize("failure", ["stall", "dead"])
def test_a_stalled_or_dead_stream_ends_the_run_with_a_clear_error(tmp_path, stream, failure):
    srv, pub = stream
    flow = _flow(tmp_path, srv.url, sink=False)
    proc = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "run", str(flow), "--no-record", "--quiet"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    lines = _watch(proc)
    try:
        deadline = time.monotonic() + 30
        while srv.frames_served < 30 and time.monotonic() < deadline and proc.poll() is None:  # streaming
            time.sleep(0.05)
        assert srv.frames_served >= 30, "\n".join(ln for _, ln in lines)
        if failure == "stall":
            t0 = pub.pause()
        else:
            t0 = time.monotonic()
            srv.close()
        rc = proc.wait(timeout=20)
        t_exit = time.monotonic()
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "\n".join(ln for _, ln in lines)
    want = "stalled: no new frame for" if failure == "stall" else "lost: the stream ended or its connection dropped"
    t_err = next(t for t, ln in lines if want in ln and "ERROR" in ln)
    print(f"{failure}: error logged {t_err - t0:.2f} s after the last frame, run ended after {t_exit - t0:.2f} s")
    assert rc == 1, text
    assert f"[cam] ERROR cam: camera '{srv.url}': " in text and "ERROR: node 'cam' exited with code 1" in text
    assert t_err - t0 < (1.2 if failure == "stall" else 1.0)
    assert t_exit - t0 < 4.0


def test_camera_node_with_a_bad_source_fails_clearly(tmp_path):
    port = _free_port()
    r = _run(_flow(tmp_path, f"http://127.0.0.1:{port}/stream.mjpg", ", open_timeout_s: 1.0", sink=False), timeout=60)
    assert r.returncode == 1
    assert f"connection refused by 127.0.0.1:{port} (is the camera server running?)" in r.stderr
    assert "ERROR: node 'cam' exited with code 1" in r.stderr


def test_camera_node_plays_a_file_on_ticks_and_finishes(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for i in range(30):
        w.write(np.full((48, 64, 3), 5 * i, np.uint8))
    w.release()
    flow = _flow(tmp_path, str(path), ", max_fps: 12.0", sink=False)
    flow.write_text(flow.read_text().replace("stall_timeout_s: 0.5, max_fps: 12.0}",
                                             "stall_timeout_s: 0.5, max_fps: 12.0}\n    inputs: {tick: timer/hz/20}"))
    summary = tmp_path / "summary.json"
    r = _run(flow, "--summary", str(summary))
    assert r.returncode == 0, r.stderr
    assert "end of the video file after" in r.stderr
    import json

    sent = json.loads(summary.read_text())["nodes"]["cam"]["out"]["frame"]
    assert 6 <= sent <= 13, sent  # 1 s of video, published at most 12 times a second
