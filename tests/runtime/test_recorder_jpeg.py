"""`recording: {jpeg_quality: Q}` records RGB frames as JPEG: every frame kept, far fewer bytes."""

from __future__ import annotations

from flow_helpers import cli, write_flow

from swim_flow.rrd import rows, topic_counts

FLOW = """
name: jpeg-rec
nodes:
  - id: source
    node: frame_source
    params: {{width: 320, height: 240, count: 12}}
    inputs: {{tick: timer/hz/50}}
  - id: sink
    node: count_sink
    params: {{count: 12}}
    inputs: {{in: source/frame}}
    finishes_run: true
recording: {{jpeg_quality: {q}}}
"""


def _record(tmp_path, q: int):
    flow = write_flow(tmp_path, FLOW.format(q=q), name=f"flow{q}.yaml")
    rrd = tmp_path / f"q{q}.rrd"
    r = cli("run", str(flow), "--record", str(rrd), "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    return rrd


def test_jpeg_recording_keeps_every_frame_in_fewer_bytes(tmp_path):
    raw, jpeg = _record(tmp_path, 0), _record(tmp_path, 80)
    assert topic_counts(raw)["source/frame"] == topic_counts(jpeg)["source/frame"] == 12
    assert len(rows(jpeg, "source/frame", "EncodedImage:blob")) == 12
    assert not rows(raw, "source/frame", "EncodedImage:blob") and rows(raw, "source/frame", "Image:buffer")
    assert jpeg.stat().st_size * 3 < raw.stat().st_size


def test_a_quality_outside_0_100_is_refused_with_its_key(tmp_path):
    flow = write_flow(tmp_path, FLOW.format(q=101))
    r = cli("validate", str(flow))
    assert r.returncode == 2 and "recording.jpeg_quality" in r.stderr, r.stderr
