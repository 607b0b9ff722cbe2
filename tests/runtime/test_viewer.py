"""swim-flow view: the bundled Rerun web viewer served on 127.0.0.1, and nothing left running after."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid

import numpy as np
import pytest
from flow_helpers import ROOT, processes_with, read_view_url

from swim_flow import viewer as V
from swim_flow.cli import main


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    import rerun as rr

    p = tmp_path_factory.mktemp("view") / "tiny.rrd"
    rec = rr.RecordingStream("swim-flow", recording_id="tiny-view")
    rec.save(str(p))
    for i in range(3):
        rec.set_time("wall_time", timestamp=np.datetime64(1_800_000_000_000_000_000 + i * 10**8, "ns"))
        rec.log("/motors/executed", rr.Scalars([0.1 * i, 0.0]))
    rec.flush()
    rec.disconnect()
    return p


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def test_viewer_url_points_the_page_at_the_grpc_proxy():
    assert V.viewer_url(19876, 19090) == "http://127.0.0.1:19090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A19876%2Fproxy"


def test_serve_answers_on_loopback_and_stop_leaves_nothing(rrd):
    with V.serve([rrd], port=0, web_viewer_port=0) as v:
        assert v.proc.poll() is None
        assert os.getpgid(v.proc.pid) == v.proc.pid  # its own process group, killed as one
        with urllib.request.urlopen(f"http://127.0.0.1:{v.web_viewer_port}/", timeout=5) as r:
            page = r.read().decode()
        assert "window._handle" in page and "re_viewer" in page  # the bundled web viewer
        assert _listening(v.port)
        ports = (v.port, v.web_viewer_port)
        # bound to 127.0.0.1 only, as asked
        conns = open("/proc/net/tcp").read().splitlines()[1:]
        listen = [ln.split()[1] for ln in conns if ln.split()[3] == "0A"]
        for port in ports:
            mine = [a for a in listen if int(a.split(":")[1], 16) == port]
            assert mine and all(a.split(":")[0] == "0100007F" for a in mine), (port, mine)
    assert v.proc.returncode is not None
    assert not any(_listening(p) for p in ports)


def test_view_refuses_bad_input_before_starting_anything(rrd, tmp_path, capsys):
    text = tmp_path / "a.rrd"
    text.write_text("hello")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        cases = [
            ([str(tmp_path / "missing.rrd")], "No such file or directory"),
            ([str(text)], "not a readable Rerun recording"),
            ([str(tmp_path)], "is a directory"),
            ([str(rrd), "--port", str(busy.getsockname()[1])], "is in use"),
            ([str(rrd), "--port", "0", "--web-viewer-port", "70000"], "not a TCP port"),
        ]
        for argv, want in cases:
            rc = main(["view", "--no-open", *argv])
            err = capsys.readouterr().err.strip().splitlines()
            assert rc == 2 and len(err) == 1, (argv, err)
            assert err[0].startswith("swim-flow view: error: ") and want in err[0], (argv, err)
    finally:
        busy.close()


def _ignore_sigint() -> None:  # in the child before exec: what a parent that ignores Ctrl-C passes on
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _start_view(rrd, marker: str, sigint_ignored: bool = False) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "swim_flow.cli", "view", "--no-open", "--port", "0",
                             "--web-viewer-port", "0", str(rrd)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "SWIM_VIEW_TEST": marker},
                            preexec_fn=_ignore_sigint if sigint_ignored else None)
    url, out = read_view_url(proc)
    assert url, (out, proc.poll())
    return proc, url


@pytest.mark.parametrize("how,sigint_ignored", [(signal.SIGINT, False), (signal.SIGINT, True), (signal.SIGTERM, False),
                                                (signal.SIGKILL, False)],
                         ids=["ctrl-c", "ctrl-c-started-with-sigint-ignored", "sigterm", "sigkill"])
def test_cli_prints_the_url_and_stopping_it_stops_the_server(rrd, how, sigint_ignored):
    """Ctrl-C and SIGTERM stop the server's process group; a killed CLI takes it along (PDEATHSIG).
    Ctrl-C works even when the CLI was started with SIGINT ignored (an earlier in-process run in
    the same test process left it so, and the CLI hung for 30 s)."""
    marker = uuid.uuid4().hex
    proc, url = _start_view(rrd, marker, sigint_ignored)
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            assert r.status == 200
        servers = processes_with(marker)
        assert len(servers) >= 2  # swim-flow view and the rerun server it started
        proc.send_signal(how)
        # stop() gives the server 5 s to take SIGTERM, then 5 s more after SIGKILL; on a loaded
        # 2-core machine the whole took > 15 s once (of many runs)
        assert proc.wait(30) == (-signal.SIGKILL if how == signal.SIGKILL else 0), proc.stderr.read()
        deadline = time.monotonic() + 10
        while processes_with(marker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert processes_with(marker) == []
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in processes_with(marker):  # only if the test failed: what this test started
            os.kill(pid, signal.SIGKILL)
