"""``swim-flow view FILE.rrd ...``: recordings in the Rerun web viewer, served on 127.0.0.1 only.

Runs the native server bundled with rerun-sdk (``rerun_cli/rerun``, not the ``rerun`` console
script, which is a Python wrapper around it) as
``rerun --serve-web --bind 127.0.0.1 --port P --web-viewer-port Q FILE...``: a gRPC server holding
the recordings on P and the bundled web viewer (HTML + Wasm, offline) on Q. Open
``http://127.0.0.1:Q/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3AP%2Fproxy`` (:func:`viewer_url`).

The server runs in its own process group and gets SIGTERM if this process dies
(PR_SET_PDEATHSIG); Ctrl-C or SIGTERM stops the group, so nothing is left running.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from .errors import UserError

HOST = "127.0.0.1"
DEFAULT_PORT = 9876  # Rerun's own defaults
DEFAULT_WEB_VIEWER_PORT = 9090


class ViewerError(UserError):
    """The viewer cannot be served (a port in use, no rerun binary, the server died at start)."""


def rerun_binary() -> Path:
    """The native ``rerun`` binary shipped in rerun-sdk's ``rerun_cli`` package (or $RERUN_CLI_PATH)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        path = Path(override)
    else:
        try:
            import rerun_cli
        except ImportError:
            raise ViewerError("the rerun viewer is not installed (rerun-sdk provides rerun_cli)") from None
        path = Path(rerun_cli.__file__).with_name("rerun")
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise ViewerError(f"no executable rerun binary at {path}")
    return path


def viewer_url(port: int, web_viewer_port: int) -> str:
    """The page that opens the web viewer on the recordings the gRPC server on ``port`` holds."""
    return f"http://{HOST}:{web_viewer_port}/?url=" + urllib.parse.quote(f"rerun+http://{HOST}:{port}/proxy", safe="")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _check_port(port: int, option: str) -> int:
    if port == 0:
        return _free_port()
    if not 1 <= port <= 65535:
        raise ViewerError(f"{option} {port}: not a TCP port (1-65535, or 0 for a free one)")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((HOST, port))
        except OSError:
            raise ViewerError(f"{option} {port}: {HOST}:{port} is in use (another viewer?); choose another "
                              f"port, or 0 for a free one") from None
    return port


def _die_with_parent() -> None:  # runs in the child between fork and exec
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
        except OSError:
            pass


class Viewer:
    """A running ``rerun --serve-web`` (use as a context manager, or call :meth:`stop`)."""

    def __init__(self, proc: subprocess.Popen, port: int, web_viewer_port: int, files: list[str]) -> None:
        self.proc, self.port, self.web_viewer_port, self.files = proc, port, web_viewer_port, files
        self.url = viewer_url(port, web_viewer_port)

    def wait_ready(self, timeout_s: float = 30.0) -> float:
        """Block until the web page is served and the gRPC port accepts connections; seconds taken."""
        t0 = time.monotonic()
        page = f"http://{HOST}:{self.web_viewer_port}/"
        while True:
            rc = self.proc.poll()
            if rc is not None:
                raise ViewerError(f"the rerun server exited with code {rc} while starting "
                                  f"(its messages, if any, are above)")
            try:
                with urllib.request.urlopen(page, timeout=1.0) as r:
                    page_ok = r.status == 200
                with socket.create_connection((HOST, self.port), timeout=1.0):
                    pass
                if page_ok:
                    return time.monotonic() - t0
            except (OSError, urllib.error.URLError):
                pass
            if time.monotonic() - t0 > timeout_s:
                self.stop()
                raise ViewerError(f"the rerun server did not answer on {HOST}:{self.web_viewer_port} within "
                                  f"{timeout_s:.0f} s")
            time.sleep(0.1)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM the server's process group, SIGKILL it if it lingers; its exit code."""
        if self.proc.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(timeout_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        return self.proc.poll()

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def serve(files: list[str | Path], port: int = DEFAULT_PORT, web_viewer_port: int = DEFAULT_WEB_VIEWER_PORT,
          ready_timeout_s: float = 30.0) -> Viewer:
    """Check the recordings, start the server on 127.0.0.1 and return once it answers.

    A missing file is a FileNotFoundError, a file that is not a recording an
    :class:`swim_flow.rrd.RrdError`, a port in use a :class:`ViewerError` (port 0: a free one).
    """
    from .rrd import check_readable

    if not files:
        raise ViewerError("give at least one recording (.rrd)")
    for f in files:
        check_readable(f)
    binary = rerun_binary()
    port = _check_port(port, "--port")
    web_viewer_port = _check_port(web_viewer_port, "--web-viewer-port")
    if port == web_viewer_port:
        raise ViewerError(f"--port and --web-viewer-port must differ (both {port})")
    # the server keeps what it loaded for viewers that connect later, and drops the oldest data
    # beyond its limit (default 1 GiB): make room for all the files, with a margin
    total = sum(Path(f).stat().st_size for f in files)
    limit_mib = max(1024, math.ceil(2 * total / 2**20))
    cmd = [str(binary), "--serve-web", "--bind", HOST, "--port", str(port), "--web-viewer-port",
           str(web_viewer_port), "--server-memory-limit", f"{limit_mib}MiB", *[str(f) for f in files]]
    env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                            preexec_fn=_die_with_parent)
    viewer = Viewer(proc, port, web_viewer_port, [str(f) for f in files])
    try:
        viewer.wait_ready(ready_timeout_s)
    except BaseException:
        viewer.stop()
        raise
    return viewer


def cmd_view(args: argparse.Namespace) -> int:
    def on_stop(*_):
        for s in (signal.SIGINT, signal.SIGTERM):  # one stop: a second Ctrl-C must not cut the shutdown short
            signal.signal(s, signal.SIG_IGN)
        raise KeyboardInterrupt

    # both installed explicitly: a process started with SIGINT ignored (a launcher or a test
    # runner that ignores it passes that on) would otherwise never see Ctrl-C
    previous = {s: signal.signal(s, on_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    viewer = None
    try:
        t0 = time.monotonic()
        viewer = serve(args.files, args.port, args.web_viewer_port)
        n = len(args.files)
        print(f"serving {n} recording{'s' if n > 1 else ''} on {HOST} (ready in {time.monotonic() - t0:.1f} s); "
              f"open:\n  {viewer.url}\nCtrl-C stops the viewer.", flush=True)
        if not args.no_open:
            import webbrowser

            if not webbrowser.open(viewer.url):
                print("(no browser found here: open the address above yourself)", flush=True)
        rc = viewer.proc.wait()
        if rc != 0:
            raise ViewerError(f"the rerun server stopped with code {rc}")
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        if viewer is not None:
            viewer.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "view", help="open recordings in the Rerun web viewer (served on 127.0.0.1, offline)",
        description="Serve .rrd recordings with the web viewer bundled in rerun-sdk, on 127.0.0.1 only, and "
                    "print the address to open (and open it in a browser unless --no-open). Several files "
                    "appear as several recordings; to see two runs side by side, make one recording with "
                    "`swim-flow compare`. Ctrl-C stops the server.")
    p.add_argument("files", nargs="+", metavar="FILE.rrd")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"gRPC port the viewer reads the recordings from (default {DEFAULT_PORT}; 0: a free one)")
    p.add_argument("--web-viewer-port", type=int, default=DEFAULT_WEB_VIEWER_PORT,
                   help=f"HTTP port of the web viewer page (default {DEFAULT_WEB_VIEWER_PORT}; 0: a free one)")
    p.add_argument("--no-open", action="store_true", help="only print the address; do not start a browser")
    p.set_defaults(func=cmd_view)
