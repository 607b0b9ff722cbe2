"""``swim_demos.report.training_coverage`` / ``scripts/train_coverage.py``: training-split success split
by whether the dataset demonstrates the evaluated draw."""

from __future__ import annotations

import json

import pytest
from script_helpers import load_script

from swim_demos.report import training_coverage



def _rows():
    return [{"condition_id": "grasping-train-0000", "target_shape": "box", "success": True},
            {"condition_id": "grasping-train-0001", "target_shape": "box", "success": False},
            {"condition_id": "grasping-train-0002", "target_shape": "box", "success": True},  # redrawn, grasped anyway
            {"condition_id": "grasping-train-0003", "target_shape": "box", "success": False},
            {"condition_id": "grasping-train-0004", "target_shape": "star", "success": True}]


def _episodes():  # slots 2 and 3 were redrawn: their demos are of draw 1
    return [{"condition_id": c} for c in ("grasping-train-0000", "grasping-train-0001", "grasping-train-0002.d1",
                                          "grasping-train-0003.d1", "grasping-train-0004", "grasping-train-0004")]


def test_counts_split_by_demonstrated_draw():
    t = training_coverage(_rows(), _episodes())
    assert t == {"box": {"demonstrated": [1, 2], "redrawn": [1, 2]}, "star": {"demonstrated": [1, 1], "redrawn": [0, 0]}}


def test_a_test_split_result_is_refused_by_line():
    rows = _rows() + [{"condition_id": "grasping-test-0007", "target_shape": "box", "success": True}]
    with pytest.raises(ValueError, match="result 6: needs a training condition_id"):
        training_coverage(rows, _episodes())


def test_script_prints_the_table_and_names_a_missing_file(tmp_path, capsys):
    mod = load_script("train_coverage")
    (tmp_path / "r.jsonl").write_text("".join(json.dumps(r) + "\n" for r in _rows()))
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in _episodes()))
    assert mod.main(["--eval", str(tmp_path / "r.jsonl"), "--data", str(tmp_path / "data")]) == 0
    assert "| box | 1/2 | 1/2 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        mod.main(["--eval", str(tmp_path / "nope.jsonl"), "--data", str(tmp_path / "data")])
    assert "nope.jsonl: no such file" in capsys.readouterr().err
