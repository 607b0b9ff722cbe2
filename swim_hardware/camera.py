"""FrameGrabber: the newest frame of a camera (USB index, stream URL or video file), never a stale one.

``cv2.VideoCapture`` buffers: FFmpeg and V4L2 queue frames, so a consumer that reads only when it
needs a frame gets an old one. A reader thread here reads continuously and keeps only the newest
frame with its host wall-clock capture time and a sequence number. A source that stops delivering
is reported, not waited on: ``CameraStalled`` after ``stall_timeout_s`` without a new frame,
``CameraLost`` (a ``CameraStalled``) as soon as a read fails (stream closed, device unplugged).

Sources: ``"0"`` (a USB/V4L2 device index), ``http(s)://`` / ``rtsp://`` / ``rtmp://`` / ``udp://``
/ ``tcp://`` stream URLs (FFmpeg), or a video file path (paced at its frame rate, so it behaves
like a camera; ``loop_file`` restarts it, otherwise ``SourceEnded`` after the last frame).
"""

from __future__ import annotations

import os
import re
import socket
import threading
import time
from typing import NamedTuple
from urllib.parse import urlparse

import numpy as np

STREAM_SCHEMES = ("http", "https", "rtsp", "rtsps", "rtmp", "udp", "tcp")


class CameraError(RuntimeError):
    """A camera problem; the message names the source."""


class CameraOpenError(CameraError):
    """The source could not be opened."""


class CameraStalled(CameraError):
    """No new frame within the stall timeout."""


class CameraLost(CameraStalled):
    """The source stopped: a read failed (connection dropped, device gone)."""


class SourceEnded(Exception):
    """A video file (without looping) has delivered its last frame."""


class Frame(NamedTuple):
    rgb: np.ndarray  # HxWx3 uint8
    capture_time: float  # host wall clock (time.time()) when the frame was read from the source
    seq: int  # 1, 2, ... frames read from this source


def classify(source: str) -> tuple[str, str | int]:
    """``("usb", index)``, ``("stream", url)`` or ``("file", path)``; raises on a malformed source."""
    if not isinstance(source, str) or not source.strip():
        raise CameraOpenError(f"camera source {source!r}: expected a device index (\"0\"), a stream URL or a file")
    s = source.strip()
    if re.fullmatch(r"\d+", s):
        return "usb", int(s)
    m = re.match(r"([A-Za-z][A-Za-z0-9+.-]*)://", s)
    if m:
        if m.group(1).lower() not in STREAM_SCHEMES:
            raise CameraOpenError(f"camera source {s!r}: unsupported URL scheme {m.group(1)!r} "
                                  f"(supported: {', '.join(STREAM_SCHEMES)})")
        return "stream", s
    return "file", s


class FrameGrabber:
    """Reads a camera in a thread and hands out its newest frame."""

    def __init__(self, source: str, stall_timeout_s: float = 0.5, loop_file: bool = False,
                 open_timeout_s: float = 10.0, first_frame_timeout_s: float = 2.0) -> None:
        import cv2

        if not stall_timeout_s > 0:
            raise ValueError(f"stall_timeout_s: must be > 0, got {stall_timeout_s}")
        self.source = str(source)
        self.kind, target = classify(self.source)
        self.stall_timeout_s = float(stall_timeout_s)
        self.first_frame_timeout_s = max(float(first_frame_timeout_s), self.stall_timeout_s)
        self.loop_file = bool(loop_file)
        self._cap = self._open(cv2, target, open_timeout_s)
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.source_fps = fps if 0 < fps < 1000 else 0.0
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._error: CameraError | None = None
        self._ended = False
        self._stop = threading.Event()
        self._opened_at = time.monotonic()
        self._last_mono = None  # monotonic time of the newest frame
        self._thread = threading.Thread(target=self._reader, name=f"grabber-{self.kind}", daemon=True)
        self._thread.start()

    # ----- opening ------------------------------------------------------------------------------
    def _open(self, cv2, target, open_timeout_s: float):
        if self.kind == "usb":
            cap = cv2.VideoCapture(target, cv2.CAP_ANY)
            if cap.isOpened():
                cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            why = f"USB camera index {target} could not be opened (no such device, or it is busy)"
        elif self.kind == "stream":
            # an IP camera that is still booting refuses connections: keep trying until the timeout
            # (only then: a 404 or a stream without video will not get better)
            deadline = time.monotonic() + open_timeout_s
            read_ms = int(max(1.0, 2 * self.stall_timeout_s) * 1000)
            while True:
                ms = int(max(0.1, deadline - time.monotonic()) * 1000)
                cap = cv2.VideoCapture(target, cv2.CAP_FFMPEG,
                                       [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, read_ms])
                if cap.isOpened():
                    why = ""
                    break
                cap.release()
                why = _diagnose_stream(target)
                if not why.startswith("connection refused") or time.monotonic() >= deadline:
                    if why.startswith("connection refused"):
                        why += f" (tried for {open_timeout_s:g} s)"
                    break
                time.sleep(0.2)
        else:
            if not os.path.isfile(target):
                raise CameraOpenError(f"camera source {self.source!r}: no such video file "
                                      f"(nor a device index or a stream URL)")
            cap = cv2.VideoCapture(target, cv2.CAP_FFMPEG)
            why = "the file could not be opened as a video (FFmpeg)"
        if not cap.isOpened():
            cap.release()
            raise CameraOpenError(f"camera source {self.source!r}: {why}")
        return cap

    # ----- the reader thread --------------------------------------------------------------------
    def _reader(self) -> None:
        import cv2

        cap, seq = self._cap, 0
        period = 1.0 / self.source_fps if self.kind == "file" and self.source_fps > 0 else 0.0
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                ok, bgr = cap.read()
                if not ok and self.kind == "file" and self.loop_file and seq > 0:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    ok, bgr = cap.read()
                if not ok or bgr is None:
                    with self._cond:
                        if self.kind == "file" and not self.loop_file:
                            self._ended = True
                        elif not self._stop.is_set():
                            what = ("the device stopped delivering frames (unplugged?)" if self.kind == "usb"
                                    else "the stream ended or its connection dropped" if self.kind == "stream"
                                    else "the file could not be read again from the start")
                            self._error = CameraLost(f"camera {self.source!r}: lost: {what} after frame #{seq}")
                        self._cond.notify_all()
                    return
                now, mono = time.time(), time.monotonic()
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
                seq += 1
                with self._cond:
                    self._latest = Frame(rgb, now, seq)
                    self._last_mono = mono
                    self._cond.notify_all()
                if period:
                    next_t += period
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        self._stop.wait(delay)
                    else:
                        next_t = time.monotonic()
        except Exception as exc:  # noqa: BLE001 - any OpenCV failure is a lost camera
            with self._cond:
                self._error = CameraLost(f"camera {self.source!r}: lost: {type(exc).__name__}: {exc}")
                self._cond.notify_all()
        finally:
            cap.release()

    # ----- consumer side ------------------------------------------------------------------------
    def _deadline(self) -> float:
        if self._last_mono is None:
            return self._opened_at + self.first_frame_timeout_s
        return self._last_mono + self.stall_timeout_s

    def _raise_if_bad(self, now: float) -> None:
        if self._error is not None:
            raise self._error
        if self._ended:
            raise SourceEnded(f"camera {self.source!r}: end of the video file")
        if self._stop.is_set():
            raise CameraError(f"camera {self.source!r}: the grabber is closed")
        if self.kind == "file":
            return  # a file cannot stall; it ends or fails
        if now > self._deadline():
            if self._last_mono is None:
                raise CameraStalled(f"camera {self.source!r}: stalled: no frame within "
                                    f"{self.first_frame_timeout_s:.2f} s of opening")
            age = now - self._last_mono
            raise CameraStalled(f"camera {self.source!r}: stalled: no new frame for {age:.2f} s "
                                f"(stall_timeout_s={self.stall_timeout_s:g}) after frame #{self._latest.seq}")

    def read(self, timeout: float | None = None, newer_than: int = 0) -> Frame | None:
        """The newest frame once its seq exceeds ``newer_than``; None if ``timeout`` passes first.

        Raises ``CameraStalled`` / ``CameraLost`` / ``SourceEnded`` as soon as that is the case.
        """
        end = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                now = time.monotonic()
                f = self._latest
                if f is not None and f.seq > newer_than and self._error is None:
                    return f
                self._raise_if_bad(now)
                wake = self._deadline() if self.kind != "file" else now + 0.5
                if end is not None:
                    if now >= end:
                        return None
                    wake = min(wake, end)
                self._cond.wait(max(0.0, wake - now) + 1e-3)

    def latest(self) -> Frame | None:
        """The newest frame so far (None before the first); raises if the source is stalled or lost."""
        with self._cond:
            self._raise_if_bad(time.monotonic())
            return self._latest

    def check(self) -> None:
        """Raise ``CameraStalled`` / ``CameraLost`` / ``SourceEnded`` if that is the source's state."""
        self.latest()

    @property
    def status(self) -> str:
        """``opening``, ``streaming``, ``stalled``, ``lost``, ``ended`` or ``closed``."""
        try:
            f = self.latest()
        except CameraLost:
            return "lost"
        except CameraStalled:
            return "stalled"
        except SourceEnded:
            return "ended"
        except CameraError:
            return "closed"
        return "opening" if f is None else "streaming"

    def close(self, join_s: float = 3.0) -> None:
        """Stop the reader (a blocked read returns within the stream's read timeout)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(join_s)

    def __enter__(self) -> "FrameGrabber":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _diagnose_stream(url: str) -> str:
    """Why FFmpeg could not open a stream URL, as precisely as a quick probe can tell."""
    u = urlparse(url)
    host = u.hostname or ""
    port = u.port or {"http": 80, "https": 443, "rtsp": 554, "rtsps": 322, "rtmp": 1935}.get(u.scheme.lower())
    if not host:
        return "the URL names no host"
    if port is None:
        return "FFmpeg could not open the stream"
    try:
        with socket.create_connection((host, port), timeout=1.0):
            pass
    except socket.gaierror:
        return f"cannot resolve host {host!r}"
    except ConnectionRefusedError:
        return f"connection refused by {host}:{port} (is the camera server running?)"
    except OSError as exc:
        return f"cannot connect to {host}:{port}: {exc.strerror or exc}"
    if u.scheme.lower() in ("http", "https"):
        import urllib.error
        import urllib.request

        try:
            with urllib.request.urlopen(url, timeout=2.0) as r:
                ctype = r.headers.get("Content-Type", "")
                if not ("multipart" in ctype or "jpeg" in ctype or "video" in ctype):
                    return f"the server answered with Content-Type {ctype!r}, not a camera stream"
        except urllib.error.HTTPError as exc:
            return f"the server answered HTTP {exc.code} {exc.reason}"
        except OSError as exc:
            return f"HTTP request failed: {exc}"
    return "FFmpeg could not open the stream (no video in it?)"
