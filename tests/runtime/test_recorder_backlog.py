"""The recorder says when it falls behind (it never drops), once per doubling of the backlog."""

from __future__ import annotations

import logging

import pytest

from swim_flow import recorder as R


def test_backlog_warning_once_per_doubling(tmp_path, caplog: pytest.LogCaptureFixture) -> None:
    rec = R.Recorder({"run_id": "backlog", "path": str(tmp_path / "b.rrd"),
                      "topics": [{"node": "cam", "output": "image", "types": ["image"]}]})
    item = ("swim/backlog/cam/image", b"x", None)
    with caplog.at_level(logging.WARNING, logger="recorder"):
        for _ in range(R.BACKLOG_WARN - 1):
            rec.q.put(item)
        assert rec.check_backlog() is None  # below the threshold: quiet
        rec.q.put(item)
        assert rec.check_backlog() == R.BACKLOG_WARN
        assert rec.check_backlog() is None  # same backlog: said once
        for _ in range(R.BACKLOG_WARN):
            rec.q.put(item)
        assert rec.check_backlog() == 2 * R.BACKLOG_WARN
    assert sum("falling behind" in r.message for r in caplog.records) == 2
    assert rec.q.qsize() == 2 * R.BACKLOG_WARN  # nothing was dropped
    rec.rec.disconnect()


HUNG_FINISH = """
import sys, threading
from swim_flow import recorder as R
rec = R.Recorder({"run_id": "hung", "path": sys.argv[1],
                  "topics": [{"node": "cam", "output": "image", "types": ["image"]}]})
rec.counts["cam/image"] = 3
R.Backstop(0.5, rec.on_backstop).arm()
threading.Event().wait()  # a flush or session close that never returns
"""


def test_backstop_ends_a_hung_finish_and_keeps_the_counts(tmp_path) -> None:
    """A recorder whose finish hangs (nobody left to SIGKILL it) still exits, and says so."""
    import json
    import subprocess
    import sys
    import time

    path = tmp_path / "h.rrd"
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", HUNG_FINISH, str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1, p.stderr
    assert time.monotonic() - t0 < 30
    assert "did not finish within" in p.stderr
    counts = json.loads((tmp_path / "h.rrd.counts.json").read_text())
    assert counts["incomplete"] is True and counts["counts"] == {"cam/image": 3}


SLOW_FLUSH = """
import sys
from swim_flow import recorder as R
rec = R.Recorder({"run_id": "slow", "path": sys.argv[1],
                  "topics": [{"node": "cam", "output": "image", "types": ["image"]}]})
rec.counts["cam/image"] = 2
real_flush = rec.rec.flush
def timed_out(**kw):
    real_flush(timeout_sec=0)  # started, not waited for: what a loaded machine's 5 s ends in
    raise RuntimeError("Flush timed out - not all log messages were sent")
rec.rec.flush = timed_out
class Pub:
    def put(self, payload): print("final stats sent")
R.Backstop(30, rec.on_backstop).arm()
rec.finish(Pub())
"""


def test_a_flush_that_times_out_still_closes_the_file_with_its_footer(tmp_path) -> None:
    """rerun's flush raises when it overruns its timeout; the finish goes on, so the file is
    closed (footer written) and the counts are complete, and the slowness is said."""
    import json
    import subprocess
    import sys
    import warnings

    from rerun.chunk import RrdReader

    path = tmp_path / "s.rrd"
    p = subprocess.run([sys.executable, "-c", SLOW_FLUSH, str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "flush took over" in p.stderr and "final stats sent" in p.stdout
    counts = json.loads((tmp_path / "s.rrd.counts.json").read_text())
    assert "incomplete" not in counts and counts["counts"] == {"cam/image": 2}
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        RrdReader(path).recordings()
    assert not [w for w in seen if "footer" in str(w.message).lower()], [str(w.message) for w in seen]


SIGNAL_STORM = """
import queue, signal, sys, time
from swim_flow import recorder as R
rec = R.Recorder({"run_id": "storm", "path": sys.argv[1],
                  "topics": [{"node": "cam", "output": "image", "types": ["image"]}]})
signal.signal(signal.SIGUSR1, lambda *_: None)  # returns, as the recorder's SIGTERM handler does
print("ready", flush=True)
end = time.monotonic() + 3.0
while time.monotonic() < end:  # the recorder loop's wait, with a very short timeout
    try:
        rec.q.get(timeout=0.001)
    except queue.Empty:
        pass
signal.signal(signal.SIGUSR1, signal.SIG_IGN)  # the storm goes on until we have exited
print("done", flush=True)
rec.rec.disconnect()
"""


def test_the_recorders_wait_ends_under_a_storm_of_signals(tmp_path) -> None:
    """A signal that interrupts the recorder's queue wait must not turn it into a wait forever
    (CPython 3.11's SimpleQueue.get(timeout) does: the recorder never finished after SIGTERM)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    p = subprocess.Popen([sys.executable, "-c", SIGNAL_STORM, str(tmp_path / "st.rrd")],
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    sent, t0 = 0, time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 15.0:
        os.kill(p.pid, signal.SIGUSR1)
        sent += 1
        time.sleep(0.0005)
    hung = p.poll() is None
    if hung:
        p.kill()
    out = p.communicate()[0]
    assert not hung, f"the wait hung after {sent} signals"
    assert p.returncode == 0 and "done" in out and sent > 500
