"""The experimenter channel: what a person does in a lab, as a small HTTP/JSON API on 127.0.0.1.

Only test and trial harnesses use it — never a deployment node. It is the twin's equivalent of a
person who resets the robot, lays out a trial's objects, moves a calibration board, and judges
the outcome (the referee: the existing success checks on the twin's true state).

==========  =================  ==========================================================
method      path               body / answer
==========  =================  ==========================================================
GET         /status            plant and camera statistics, the laid-out condition
POST        /layout            ``{"scene": <SceneSpec dict>, "placement_seed": int}`` ->
                               ``{"placed": <the spec as actually placed>}``
POST        /reset             robot back to its reset pose -> ``{"ok": true}``
POST        /board             ``{"pose": [x, y, z, roll, pitch, yaw] | null}`` (m, rad)
GET         /verdict           ``{"success", "task", "reason", "metrics"}``
GET         /truth             true backbone, object poses, tendon lengths (for recordings)
==========  =================  ==========================================================

Errors answer 400 (bad request: the message names the key) or 404 (unknown path) with
``{"error": "..."}``; the server never dies on a bad request.
"""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable

MAX_BODY = 1 << 20  # 1 MiB: a scene spec is a few hundred bytes

Handler = Callable[[dict | None], dict]


class ExperimenterError(RuntimeError):
    """The experimenter channel refused a request or could not be reached."""


class ExperimenterServer:
    """Serves ``routes`` (``(method, path) -> handler(body) -> answer``) on 127.0.0.1."""

    def __init__(self, routes: dict[tuple[str, str], Handler], host: str = "127.0.0.1", port: int = 0) -> None:
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"experimenter channel binds to loopback only, not {host!r}")
        self.routes = routes
        server = self

        class _Req(BaseHTTPRequestHandler):
            def log_message(self, fmt: str, *args: Any) -> None:  # keep the node's log readable
                pass

            def _answer(self, code: int, body: dict) -> None:
                data = json.dumps(body, default=_plain).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def _handle(self, method: str) -> None:
                route = server.routes.get((method, self.path.split("?")[0]))
                if route is None:
                    known = ", ".join(f"{m} {p}" for m, p in server.routes)
                    return self._answer(404, {"error": f"no such request {method} {self.path} (known: {known})"})
                body = None
                if method == "POST":
                    n = int(self.headers.get("Content-Length") or 0)
                    if n > MAX_BODY:
                        return self._answer(400, {"error": f"request body of {n} bytes exceeds {MAX_BODY}"})
                    try:
                        body = json.loads(self.rfile.read(n) or b"{}")
                    except (ValueError, UnicodeDecodeError) as exc:
                        return self._answer(400, {"error": f"request body is not JSON: {exc}"})
                    if not isinstance(body, dict):
                        return self._answer(400, {"error": "request body must be a JSON object"})
                try:
                    self._answer(200, route(body))
                except (ValueError, KeyError, TypeError) as exc:
                    self._answer(400, {"error": f"{type(exc).__name__}: {exc}"})
                except Exception as exc:  # the channel outlives any one bad request
                    self._answer(500, {"error": f"{type(exc).__name__}: {exc}"})

            def do_GET(self) -> None:
                self._handle("GET")

            def do_POST(self) -> None:
                self._handle("POST")

        self._httpd = ThreadingHTTPServer((host, port), _Req)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="experimenter", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()


def _plain(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "value"):  # enums
        return value.value
    raise TypeError(f"cannot encode {type(value).__name__}")


class ExperimenterClient:
    """What a harness calls: ``ExperimenterClient("http://127.0.0.1:PORT").layout(spec, seed)``."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self.url = url.rstrip("/")
        self.timeout = timeout

    def _call(self, method: str, path: str, body: dict | None = None) -> dict:
        data = None if body is None else json.dumps(body, default=_plain).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as exc:
            try:
                msg = json.loads(exc.read()).get("error", "")
            except ValueError:
                msg = ""
            raise ExperimenterError(f"{method} {path}: HTTP {exc.code}: {msg}") from None
        except (urllib.error.URLError, OSError) as exc:
            raise ExperimenterError(f"experimenter channel {self.url} not reachable: {exc}") from None

    def status(self) -> dict:
        return self._call("GET", "/status")

    def layout(self, spec: Any, placement_seed: int = 0) -> dict:
        scene = spec.to_dict() if hasattr(spec, "to_dict") else spec
        return self._call("POST", "/layout", {"scene": scene, "placement_seed": int(placement_seed)})["placed"]

    def reset(self) -> None:
        self._call("POST", "/reset", {})

    def place_board(self, pose: list[float] | None) -> None:
        self._call("POST", "/board", {"pose": pose})

    def verdict(self) -> dict:
        return self._call("GET", "/verdict")

    def truth(self) -> dict:
        return self._call("GET", "/truth")
