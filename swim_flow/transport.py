"""Zenoh configuration and key expressions shared by launcher, nodes and recorder.

Keys: data ``swim/<run>/<node>/<output>``; control ``swim/<run>/@ctl``; per-node statistics
``swim/<run>/@stats/<node>``; liveliness ``swim/<run>/@alive/<node>``, ``@ready/<node>`` and
``@started`` (declared by the launcher once every node is ready).
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import sys
from typing import Any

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


RECORDER_ID = "~recorder"


def free_port(host: str = "127.0.0.1") -> int:
    """A currently free TCP port (so parallel runs do not collide)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def make_config(mode: str = "peer", listen: list[str] | None = None, connect: list[str] | None = None,
                multicast: bool = False) -> Any:
    """A Zenoh config: peer mode, multicast scouting off, explicit endpoints only."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    if listen and mode != "client":
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


def open_session(cfg: dict) -> Any:
    """Open a session from the JSON-able dict the launcher hands to a child process."""
    import zenoh

    return zenoh.open(make_config(cfg.get("mode", "peer"), cfg.get("listen"), cfg.get("connect"),
                                  cfg.get("multicast", False)))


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
