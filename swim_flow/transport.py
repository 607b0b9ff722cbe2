"""Zenoh configuration and key expressions shared by launcher, nodes and recorder.

Keys: data ``swim/<run>/<node>/<output>``; control ``swim/<run>/@ctl``; per-node statistics
``swim/<run>/@stats/<node>``; liveliness ``swim/<run>/@alive/<node>``, ``@ready/<node>``,
``@started`` (declared by a launcher once every node of the run is ready), ``@launcher/<tag>``
(one per launcher, i.e. per host of a multi-host run) with ``@launcher/<tag>/<node>`` for each node
it runs (``~recorder`` when it records), and ``@recording/<tag>`` (that launcher's recorder has
seen every node of the run, so nothing they publish is missed).

Liveliness tokens vanish when their session closes, when its process dies (the kernel closes the
TCP connection: seen within milliseconds) or when its link stops carrying anything for one lease
(``lease_ms``: a frozen host or a dropped link; Zenoh sends ``keep_alive`` = 4 keep-alives per
lease, so one lost keep-alive is not enough).
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import signal
import socket
import sys
import threading
import time
from typing import Any, Callable

PREFIX = "swim"


def data_key(run: str, node: str, output: str) -> str:
    return f"{PREFIX}/{run}/{node}/{output}"


def ctl_key(run: str) -> str:
    return f"{PREFIX}/{run}/@ctl"


def stats_key(run: str, node: str = "*") -> str:
    return f"{PREFIX}/{run}/@stats/{node}"


def alive_key(run: str, node: str = "*") -> str:
    return f"{PREFIX}/{run}/@alive/{node}"


def ready_key(run: str, node: str = "*") -> str:
    return f"{PREFIX}/{run}/@ready/{node}"


def started_key(run: str) -> str:
    return f"{PREFIX}/{run}/@started"


def launcher_key(run: str, tag: str = "**", node: str | None = None) -> str:
    """``@launcher/<tag>`` (the launcher itself) or ``@launcher/<tag>/<node>`` (a node it runs)."""
    return f"{PREFIX}/{run}/@launcher/{tag}" + (f"/{node}" if node else "")


def recording_key(run: str, tag: str = "*") -> str:
    return f"{PREFIX}/{run}/@recording/{tag}"


def key_tail(key: Any, prefix: str) -> list[str]:
    """The segments of ``key`` after ``prefix`` (``swim/r/@launcher/h/n`` -> ``["h", "n"]``)."""
    s = str(key)
    return s[len(prefix):].strip("/").split("/") if s.startswith(prefix) else []


RECORDER_ID = "~recorder"
#: Zenoh's own default link lease is 10 s; a run notices a frozen host or a dropped link within
#: this (see docs/runtime.md "Several hosts"). ``zenoh: {lease_s: ...}`` in a dataflow changes it.
DEFAULT_LEASE_MS = 2000


def host_tag() -> str:
    """This launcher's name in a run: ``<hostname>-<pid>``, restricted to key-safe characters."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", f"{socket.gethostname()}-{os.getpid()}")


def free_port(host: str = "127.0.0.1") -> int:
    """A currently free TCP port (so parallel runs do not collide)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def make_config(mode: str = "peer", listen: list[str] | None = None, connect: list[str] | None = None,
                multicast: bool = False, lease_ms: int | None = None) -> Any:
    """A Zenoh config: peer mode, multicast scouting off, explicit endpoints only.

    ``lease_ms``: a link that carries nothing (not even a keep-alive) for this long is closed and
    the liveliness tokens that came over it vanish (default :data:`DEFAULT_LEASE_MS`).
    """
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    c.insert_json5("transport/link/tx/lease", json.dumps(int(lease_ms or DEFAULT_LEASE_MS)))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    if listen and mode != "client":
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


def open_session(cfg: dict) -> Any:
    """Open a session from the JSON-able dict the launcher hands to a child process."""
    import zenoh

    return zenoh.open(make_config(cfg.get("mode", "peer"), cfg.get("listen"), cfg.get("connect"),
                                  cfg.get("multicast", False), cfg.get("lease_ms")))


class LivelinessSet:
    """The node ids whose liveliness tokens under one key expression are alive right now.

    ``on_sample`` is the zenoh liveliness-subscriber callback (PUT adds, DELETE removes the last
    key segment). ``cond`` is public so that an owner can guard its own start-up flags with the
    same condition and be woken by either; ``wait`` blocks until a predicate on the set holds.
    """

    def __init__(self) -> None:
        self.names: set[str] = set()
        self.cond = threading.Condition()

    def on_sample(self, sample: Any) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.names.add(name)
            else:
                self.names.discard(name)
            self.cond.notify_all()

    def discard(self, name: str) -> None:
        with self.cond:
            self.names.discard(name)

    def missing(self, need: set[str]) -> set[str]:
        with self.cond:
            return need - self.names

    def wait(self, done: Callable[[], bool], timeout: float, give_up: Callable[[], bool] = lambda: False,
             poll: float = 0.2) -> bool:
        """Wait (holding ``cond``) until ``done()``; False on ``give_up()`` or after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while not done():
                left = deadline - time.monotonic()
                if give_up() or left <= 0:
                    return False
                self.cond.wait(min(left, poll))
            return True


def run_then_exit(main: Callable[[], None]) -> None:
    """Run a process's ``main`` and end the process with ``os._exit``, skipping finalization.

    Zenoh's threads are native and can still be handing a sample to Python after a session has
    closed; one that takes the GIL during interpreter finalization is ended with pthread_exit
    through Rust frames and the process aborts ("FATAL: exception not rethrown", exit -6) after a
    clean stop (seen on the policy node in a full test run). With no finalization there is no such
    moment. What the interpreter would do at exit is done here: an uncaught exception is printed
    (status 1), ``SystemExit(n)`` gives status n, ``SystemExit("message")`` prints it (status 1);
    logging and the standard streams are flushed. ``main`` closes what must be closed itself.
    """
    import traceback

    code = 0
    try:
        main()
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:  # noqa: BLE001 - printed as the interpreter would, then status 1
        traceback.print_exc()
        code = 1
    finally:
        # closed already: a late SIGTERM (a node's handler raises SystemExit) must not cut this short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        flush_and_exit(code)


def flush_and_exit(code: int) -> None:
    """Flush logging and the standard streams, then end the process at once (``os._exit``)."""
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            pass
    os._exit(code)


def die_with_parent(expected_ppid: int | None) -> None:
    """Ask Linux to SIGTERM us when the launcher dies (PR_SET_PDEATHSIG); exit if it already did."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except OSError:
            pass
    if expected_ppid is not None and os.getppid() != expected_ppid:
        os._exit(1)
