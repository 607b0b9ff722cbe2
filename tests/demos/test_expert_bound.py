"""The expert's test bound (``swim_demos.report.expert_test_success``, ``scripts/expert_bound.py``):
one sequence per held-out condition, counted per target shape, the misses named."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from spirob.sampling import sample_conditions
from swim_demos.report import expert_test_success

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "expert_bound.py"


def _script():
    spec = importlib.util.spec_from_file_location("expert_bound", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bound_counts_per_target_shape_and_names_the_misses() -> None:
    """The first 12 test conditions: the canonical expert misses box 0011 (docs/tasks.md)."""
    r = expert_test_success("grasping", 12, workers=1, expert="canonical")
    shapes = [s.target.shape.value for s in sample_conditions("grasping", "test", n=12)]
    assert {k: v[1] for k, v in r["per_target_shape"].items()} == {s: shapes.count(s) for s in set(shapes)}
    assert sum(v[0] for v in r["per_target_shape"].values()) == r["successes"]
    assert "grasping-test-0011" in r["failed_ids"]
    assert r["per_target_shape"]["rectangular_prism"][0] < r["per_target_shape"]["rectangular_prism"][1]
    assert len(r["failed_ids"]) == r["n"] - r["successes"]
    assert r["expert"] == "canonical" and r["n"] == 12


def test_script_prints_the_table_and_refuses_an_unknown_expert(capsys) -> None:
    main = _script().main
    with pytest.raises(SystemExit) as exc:
        main(["--expert", "closed"])
    assert exc.value.code == 2
    assert "grasping has no expert 'closed'" in capsys.readouterr().err
    assert main(["--expert", "refined", "--conditions", "2", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "grasping, refined expert:" in out and "| target | grasped |" in out and "missed:" in out
