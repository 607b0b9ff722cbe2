"""swim-flow compare on small synthetic recordings (the entity paths of real trials, exact timing)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from synthetic_rrd import write_run

from swim_deploy import compare as C
from swim_flow.cli import main
from swim_flow.rrd import chunk_rows, has_blueprint, load_chunks, timelines, topic_counts

HOUR_NS = 3600 * 10**9


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    # the two runs an hour apart on the wall clock: trial_time must still start both at 0
    direct = write_run(d / "direct.rrd", "direct", success=False, chunks=2)
    swim = write_run(d / "swim.rrd", "swim", success=True, steps=24, start_ns=1_800_000_000_000_000_000 + HOUR_NS)
    return d, direct, swim


@pytest.fixture(scope="module")
def compared(runs, tmp_path_factory):
    d, _, _ = runs
    out = tmp_path_factory.mktemp("out")
    return C.compare(d / "direct.rrd", d / "swim.rrd", out)


def test_comparison_recording_has_both_runs_under_their_prefixes(runs, compared):
    d, _, _ = runs
    got = topic_counts(compared.rrd)
    for name in ("direct", "swim"):
        own = topic_counts(d / f"{name}.rrd")
        assert own, name
        for topic, n in own.items():  # every message of each run, re-pathed, none lost
            assert got.get(f"{name}/{topic}") == n, (name, topic)
    assert "swim/virtual_world/plan" in got and "direct/policy/chunk" in got
    assert not any(k.split("/")[0] not in ("direct", "swim") for k in got), sorted(got)
    assert has_blueprint(compared.rrd)


def test_trial_time_starts_both_runs_at_zero(runs, compared):
    d, direct, swim = runs
    assert C.TRIAL_TIME in timelines(compared.rrd)
    chunks = load_chunks(compared.rrd)
    for name, exp in (("direct", direct), ("swim", swim)):
        cam = chunk_rows(chunks, f"{name}/camera/frame", "Image:buffer", C.TRIAL_TIME)
        assert cam[0][0] == 0, name  # the first dataflow message
        rows = chunk_rows(chunks, f"{name}/motors/executed", "Scalars:scalars", C.TRIAL_TIME)
        wall = chunk_rows(chunks, f"{name}/motors/executed", "Scalars:scalars", "wall_time")
        assert len(rows) == exp["ticks"] == len(wall)
        # trial_time = wall_time - start, row for row; wall_time kept as recorded
        assert [t for t, _ in rows] == [w - exp["start_ns"] for w, _ in wall]
        # the referee sampled the body from before the run: negative trial time is kept, not clipped
        body = chunk_rows(chunks, f"{name}/referee/backbone", "LineStrips2D:strips", C.TRIAL_TIME)
        assert body[0][0] == -300_000_000 and len(body) == exp["body_rows"]


def test_summary_figures_match_the_recorded_runs(runs, compared):
    _, direct, swim = runs
    by = {r.name: r for r in compared.runs}
    assert by["direct"].kind == "direct" and by["swim"].kind == "swim"
    for name, exp in (("direct", direct), ("swim", swim)):
        r = by[name]
        assert r.steps == exp["steps"], name
        assert r.first_command_s == pytest.approx(exp["first_command_s"]), name
        assert r.execution_s == pytest.approx(exp["execution_s"]), name
    assert by["direct"].steps == 16  # 2 chunks x 8 played, the hold tick before the 2nd not counted
    assert by["direct"].outcome == "failure" and by["swim"].outcome == "success"
    assert by["swim"].planning_s == pytest.approx(1.5) and by["swim"].queries == 3
    lines = compared.text.splitlines()
    row = {cells[0]: cells[1:] for cells in (re.split(r"\s{2,}", ln.strip()) for ln in lines)}
    assert row["outcome"] == ["failure", "success"]
    assert row["steps played"] == ["16", "24"]
    assert row["planning [s]"] == ["- (online)", "1.50"]
    assert row["first command [s]"] == ["1.03", "2.03"]
    assert row["execution [s]"] == ["1.70", "2.40"]
    assert "direct: failure: wrap 10 deg is not beyond 290 deg" in lines


def test_plot_is_written(compared):
    import matplotlib.image as mpimg

    assert compared.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(compared.png)
    assert img.shape[0] > 500 and img.shape[1] > 800
    assert img[..., :3].std() > 0.05  # drawn, not blank


def test_body_shape_and_verdict_fall_back_to_the_twin_node(tmp_path):
    write_run(tmp_path / "d.rrd", "direct", body="twin", verdict="twin", success=True)
    r = C.load_run(tmp_path / "d.rrd")
    assert r.body_source == "twin/truth" and r.verdict_source == "twin/referee" and r.outcome == "success"
    assert r.first_command_s == pytest.approx(1.03)
    write_run(tmp_path / "n.rrd", "direct", verdict=None)
    r = C.load_run(tmp_path / "n.rrd")
    assert r.outcome == "unknown" and "no verdict" in r.reason


def test_body_shapes_are_read_in_the_table_frame_whichever_way_the_referee_drew_them(tmp_path):
    # trials now log /referee/backbone as the camera shows the table, (u, v) = (-y, -x); earlier
    # trials and the twin node's /twin/truth use the table frame: all three read back the same
    shapes = {}
    for name, kw in (("view", {"referee_frame": "view"}), ("table", {"referee_frame": "table"}),
                     ("twin", {"body": "twin"})):
        exp = write_run(tmp_path / f"{name}.rrd", "swim", **kw)
        run = C.load_run(tmp_path / f"{name}.rrd")
        shapes[name] = run.body
        np.testing.assert_allclose(run.body[-1], exp["last_shape"], atol=1e-6)
        assert run.body[0][1, 0] > 0 and abs(run.body[0][1, 1]) < 1e-9  # the base link along +x
    np.testing.assert_allclose(np.concatenate(shapes["view"]), np.concatenate(shapes["table"]), atol=1e-6)


def test_two_runs_of_one_kind_get_distinct_names_and_names_are_checked(runs, tmp_path):
    d, _, _ = runs
    res = C.compare(d / "swim.rrd", d / "swim.rrd", tmp_path)
    assert [r.name for r in res.runs] == ["swim_1", "swim_2"]
    assert {k.split("/")[0] for k in topic_counts(res.rrd)} == {"swim_1", "swim_2"}
    assert C.parse_names("a,b-2") == ["a", "b-2"]
    for bad in ("a", "a,a", "a,", "a/b,c", "1a,b", "a,b,c", "__x,b"):
        with pytest.raises(C.CompareError):
            C.parse_names(bad)


def test_cli_compare_prints_the_table_and_writes_the_files(runs, tmp_path, capsys):
    d, _, _ = runs
    rc = main(["compare", str(d / "swim.rrd"), str(d / "direct.rrd"), "--out", str(tmp_path / "c"),
               "--names", "S,D"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert out.splitlines()[0].split() == ["S", "D"]
    assert (tmp_path / "c" / "compare.png").is_file()
    assert {k.split("/")[0] for k in topic_counts(tmp_path / "c" / "compare.rrd")} == {"S", "D"}


def _error(capsys, *argv) -> str:
    rc = main(list(argv))
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swim-flow compare: error: "), err
    return lines[0]


def test_cli_refuses_bad_inputs_in_one_line(runs, tmp_path, capsys):
    d, _, _ = runs
    good = str(d / "swim.rrd")
    out = str(tmp_path / "o")
    text = tmp_path / "notes.rrd"
    text.write_text("not a recording\n" * 10)
    assert "not a readable Rerun recording" in _error(capsys, "compare", str(text), good, "--out", out)
    assert "No such file" in _error(capsys, "compare", good, str(tmp_path / "nope.rrd"), "--out", out)
    cut = tmp_path / "cut.rrd"
    cut.write_bytes((d / "swim.rrd").read_bytes()[:3000])
    assert "not a readable Rerun recording" in _error(capsys, "compare", str(cut), good, "--out", out)
    assert "is a directory" in _error(capsys, "compare", str(tmp_path), good, "--out", out)
    assert "--names" in _error(capsys, "compare", good, good, "--out", out, "--names", "x")
    assert "not a directory" in _error(capsys, "compare", good, good, "--out", str(text))
    assert not Path(out).exists()  # nothing written for refused inputs


def test_cli_refuses_recordings_without_the_entities_needed(tmp_path, capsys):
    import rerun as rr

    cam = tmp_path / "camera_only.rrd"
    rec = rr.RecordingStream("swim-flow", recording_id="cam")
    rec.save(str(cam))
    rec.set_time("wall_time", timestamp=np.datetime64(1_800_000_000_000_000_000, "ns"))
    rec.log("/camera/frame", rr.Image(np.zeros((4, 4, 3), np.uint8)))
    rec.flush()
    rec.disconnect()
    write_run(tmp_path / "no_body.rrd", "swim", body=None)
    ok = tmp_path / "ok.rrd"
    write_run(ok, "swim")
    msg = _error(capsys, "compare", str(cam), str(ok), "--out", str(tmp_path / "o"))
    assert "lacks /motors/executed" in msg and "/referee/backbone or /twin/truth" in msg and "/camera/frame" in msg
    msg = _error(capsys, "compare", str(ok), str(tmp_path / "no_body.rrd"), "--out", str(tmp_path / "o"))
    assert "no_body.rrd" in msg and "/referee/backbone or /twin/truth" in msg and "/motors/executed;" not in msg


def test_bad_verdict_document_is_a_user_error(tmp_path):
    import rerun as rr

    p = tmp_path / "v.rrd"
    write_run(p, "swim", verdict=None)
    # append a verdict that is not JSON, as a broken harness might
    rec = rr.RecordingStream("swim-flow", recording_id="swim-synthetic-v")
    rec.save(str(tmp_path / "v2.rrd"))
    rec.send_chunks(load_chunks(p))
    rec.set_time("wall_time", timestamp=np.datetime64(1_800_000_000_000_000_000, "ns"))
    rec.log("/referee/verdict", rr.TextDocument("success!"))
    rec.flush()
    rec.disconnect()
    with pytest.raises(C.CompareError, match="referee/verdict is not a JSON document"):
        C.load_run(tmp_path / "v2.rrd")


def test_retiming_keeps_rows_and_components():
    import pyarrow as pa
    import rerun as rr
    from rerun.chunk import Chunk

    t = np.array([5, 7, 9], dtype=np.int64) * 10**9
    chunk = Chunk.from_columns("/motors/executed",
                               indexes=[rr.TimeColumn("wall_time", timestamp=t.astype("datetime64[ns]")),
                                        rr.TimeColumn("seq", sequence=[0, 1, 2])],
                               columns=rr.Scalars.columns(scalars=[[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]))
    out = C.with_trial_time(chunk, int(6 * 10**9))
    rb = out.to_record_batch()
    assert rb.column(C.TRIAL_TIME).cast(pa.int64()).to_pylist() == [-10**9, 10**9, 3 * 10**9]
    assert set(out.timeline_names) == {"wall_time", "seq", C.TRIAL_TIME}
    assert rb.column("Scalars:scalars").to_pylist() == chunk.to_record_batch().column("Scalars:scalars").to_pylist()
    assert json.dumps(out.entity_path) == '"/motors/executed"'
