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
