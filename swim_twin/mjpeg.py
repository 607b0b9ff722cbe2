"""An MJPEG-over-HTTP camera stream, the way IP cameras and ``mjpg-streamer`` serve webcams.

``GET /stream.mjpg``: ``multipart/x-mixed-replace; boundary=frame``, one ``image/jpeg`` part
(with Content-Length) per published frame, to any number of clients; ``GET /snapshot.jpg``: the
newest frame. ``cv2.VideoCapture("http://127.0.0.1:PORT/stream.mjpg", cv2.CAP_FFMPEG)`` reads it.

Each frame is JPEG-encoded once in ``publish`` (the caller's thread); every client has its own
thread that sends the newest frame it has not sent yet, so a slow client skips frames instead of
queueing them. Binds loopback only unless ``allow_remote=True``.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

BOUNDARY = "frame"


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False
    owner: "MjpegServer"


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.0"

    def log_message(self, fmt: str, *args) -> None:  # quiet: a camera does not log every request
        pass

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        path = self.path.split("?", 1)[0]
        owner = self.server.owner
        if path == "/stream.mjpg":
            owner._stream(self)
        elif path == "/snapshot.jpg":
            jpeg, _ = owner._latest()
            if jpeg is None:
                self.send_error(503, "no frame published yet")
                return
            self.send_response(200)
            self.send_header("Content-Type", "image/jpeg")
            self.send_header("Content-Length", str(len(jpeg)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(jpeg)
        else:
            self.send_error(404, "try /stream.mjpg or /snapshot.jpg")


class MjpegServer:
    """Serves published RGB frames as an MJPEG stream on ``host:port`` (port 0 = a free port)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, quality: int = 80,
                 allow_remote: bool = False) -> None:
        if not allow_remote and not _is_loopback(host):
            raise ValueError(f"MjpegServer: refusing to bind {host!r}: only loopback addresses unless "
                             "allow_remote=True (the stream has no authentication)")
        if isinstance(quality, bool) or not isinstance(quality, int) or not 1 <= quality <= 100:
            raise ValueError(f"MjpegServer: quality must be an integer in [1, 100], got {quality!r}")
        self.quality = quality
        self._cond = threading.Condition()
        self._jpeg: bytes | None = None
        self._seq = 0
        self._closed = False
        self.frames_published = 0
        self.frames_served = 0
        self.clients = 0  # streaming now
        self.clients_total = 0
        self._conns: set[socket.socket] = set()
        try:
            self._httpd = _Server((host, port), _Handler)
        except OSError as exc:
            raise OSError(f"MjpegServer: cannot bind {host}:{port}: {exc.strerror or exc}") from exc
        self._httpd.owner = self
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="mjpeg-server", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        host = self._httpd.server_address[0]
        return f"http://{host}:{self.port}/stream.mjpg"

    def publish(self, rgb: np.ndarray) -> int:
        """JPEG-encode an HxWx3 uint8 RGB frame once and hand it to every client; returns its seq."""
        import cv2

        img = np.asarray(rgb)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"MjpegServer.publish: expected HxWx3 uint8 RGB, got {img.dtype} {img.shape}")
        ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError("MjpegServer.publish: JPEG encoding failed")
        with self._cond:
            if self._closed:
                raise RuntimeError("MjpegServer.publish: the server is closed")
            self._jpeg = buf.tobytes()
            self._seq += 1
            self.frames_published += 1
            self._cond.notify_all()
            return self._seq

    def _latest(self) -> tuple[bytes | None, int]:
        with self._cond:
            return self._jpeg, self._seq

    def _stream(self, h: _Handler) -> None:
        h.send_response(200)
        h.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        h.send_header("Cache-Control", "no-store")
        h.send_header("Connection", "close")
        h.end_headers()
        with self._cond:
            self.clients += 1
            self.clients_total += 1
            self._conns.add(h.connection)
            sent = 0
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._closed or self._seq > sent, timeout=0.5)
                    if self._closed:
                        return
                    if self._seq <= sent:
                        continue
                    jpeg, sent = self._jpeg, self._seq
                head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n").encode()
                h.wfile.write(head + jpeg + b"\r\n")
                h.wfile.flush()
                with self._cond:
                    self.frames_served += 1
        except (BrokenPipeError, ConnectionResetError, socket.timeout, OSError):
            return  # the client went away
        finally:
            with self._cond:
                self.clients -= 1
                self._conns.discard(h.connection)

    def close(self) -> None:
        """Stop serving: clients see their connection closed (a lost camera)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
            conns = list(self._conns)
        for c in conns:  # also a client blocked in a write sees the connection drop
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=2)

    def __enter__(self) -> "MjpegServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
