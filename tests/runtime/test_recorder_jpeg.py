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


LAYOUT = '''
def layout():
    import rerun.blueprint as rrb
    return rrb.Blueprint(rrb.Spatial2DView(origin="/source/frame", name="the frames"))


def broken():
    raise RuntimeError("no layout today")
'''


def test_a_dataflow_names_its_recording_blueprint_and_a_broken_one_falls_back_loudly(tmp_path):
    from swim_flow.rrd import has_blueprint

    (tmp_path / "my_layout.py").write_text(LAYOUT)
    for fn, warned in (("layout", False), ("broken", True)):
        text = FLOW.format(q=0).replace("recording: {jpeg_quality: 0}", f"recording: {{blueprint: 'my_layout:{fn}'}}")
        flow = write_flow(tmp_path, text, name=f"bp_{fn}.yaml")
        rrd = tmp_path / f"{fn}.rrd"
        r = cli("run", str(flow), "--record", str(rrd))
        assert r.returncode == 0, r.stdout + r.stderr
        assert has_blueprint(rrd) and topic_counts(rrd)["source/frame"] == 12
        assert ("recording.blueprint my_layout:broken failed (RuntimeError: no layout today)" in r.stdout + r.stderr) == warned
    bad = write_flow(tmp_path, FLOW.format(q=0).replace("recording: {jpeg_quality: 0}",
                                                        "recording: {blueprint: 'my_layout:nothing'}"), name="bad.yaml")
    v = cli("validate", str(bad))
    assert v.returncode == 2 and "recording.blueprint" in v.stderr and "no function 'nothing'" in v.stderr, v.stderr
