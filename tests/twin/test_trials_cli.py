"""`swim-flow trials` input checks: a bad --set is refused before the twin starts or anything is
written (not found trial by trial), and the per-trial dataflow file says the overrides it ran with."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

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
