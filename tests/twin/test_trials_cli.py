"""`swim-flow trials`: a bad --set is refused before the twin starts or anything is written (not
found trial by trial), the per-trial dataflow file says the overrides it ran with, and one trial
runs end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swim_twin.trials import _sets_comment

ROOT = Path(__file__).resolve().parents[2]


def test_a_bad_set_is_refused_by_name_before_any_trial(tmp_path):
    out = tmp_path / "cell"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "trials", "--dataflow", "dataflows/direct.yaml",
                        "--task", "grasping", "--n", "1", "--set", "policy.no_such_param=1", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "no_such_param" in r.stderr and "unknown parameter" in r.stderr, r.stderr
    assert not out.exists()  # refused before the twin started or a folder was made


def test_the_trial_file_names_the_overrides_and_stays_a_dataflow():
    assert _sets_comment([]) == ""
    head = _sets_comment(["motors.play=4", "policy.max_queries=26"])
    assert head == "# swim-flow trials ran this file with: --set motors.play=4 --set policy.max_queries=26\n"
    assert yaml.safe_load(head + "name: x\nnodes: []\n") == {"name": "x", "nodes": []}


@pytest.mark.slow
@pytest.mark.ci
def test_one_trial_runs_end_to_end_and_its_file_says_the_overrides(tmp_path):
    """`swim-flow trials` as a user runs it: one SWIM packing trial on the twin with a --set; the
    trial's dataflow file carries the override, the row carries the referee's verdict (never the
    deployment's), and the recording and the summary are written."""
    out = tmp_path / "cell"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "trials", "--dataflow", "dataflows/swim.yaml",
                        "--task", "packing", "--n", "1", "--set", "virtual_world.max_steps=96", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    text = (out / "trial-00.yaml").read_text()
    assert text.startswith("# swim-flow trials ran this file with: --set virtual_world.max_steps=96\n")
    flow = yaml.safe_load(text)
    ids = [n["id"] for n in flow["nodes"]]  # the harness keeps the twin: the trial reaches it as a rig
    assert "twin" not in ids and ids[:2] == ["camera", "segmenter"] and "virtual_world" in ids
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["condition_id"] == "packing-test-0000" and rows[0]["exit_code"] == 0
    assert isinstance(rows[0]["success"], bool) and rows[0]["reason"] and rows[0]["error"] == ""
    assert (out / "trial-00.rrd").stat().st_size > 0 and "packing" in (out / "summary.md").read_text()
