"""Helpers for runtime tests: run the real CLI in a subprocess and find leftover processes."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TEST_NODES = Path(__file__).resolve().parent / "test_nodes"


def write_flow(tmp_path: Path, text: str, name: str = "flow.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text).replace("@NODES@", str(TEST_NODES)))
    return p


def cli(*args: str, timeout: float = 60, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swim_flow.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, **kw)


def processes_with(marker: str) -> list[int]:
    """Pids whose environment mentions ``marker`` (every run's children carry the run id)."""
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            env = open(f"/proc/{d}/environ", "rb").read()
            stat = open(f"/proc/{d}/stat").read()
        except OSError:
            continue
        if marker.encode() in env and ") Z " not in stat:
            pids.append(int(d))
    return pids


def describe(pids: list[int]) -> list[str]:
    """What each pid runs (its command line and state), for an assertion message that names the
    process left behind."""
    out = []
    for pid in pids:
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace").strip()
            state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        except OSError:
            cmd, state = "(gone)", "-"
        out.append(f"{pid} [{state}] {cmd}")
    return out


def load_summary(p: Path) -> dict:
    return json.loads(p.read_text())


def read_view_url(proc: subprocess.Popen, timeout_s: float = 60.0) -> tuple[str | None, str]:
    """The address ``swim-flow view`` prints, read from its stdout by a thread (no blocking read here)."""
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout] + [lines.put(None)], daemon=True).start()
    out, deadline = "", time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        if line is None:
            break
        out += line
        url = next((w for w in line.split() if w.startswith("http://127.0.0.1:")), None)
        if url:
            return url, out
    return None, out
