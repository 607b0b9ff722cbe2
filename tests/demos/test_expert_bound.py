"""The expert's test bound (``swim_demos.report.expert_test_success``, ``scripts/expert_bound.py``):
one sequence per held-out condition, counted per target shape, the misses named."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
from script_helpers import load_script

from spirob.sampling import sample_conditions
from swim_demos.report import expert_test_success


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
    main = load_script("expert_bound").main
    with pytest.raises(SystemExit) as exc:
        main(["--expert", "closed"])
    assert exc.value.code == 2
    assert "grasping has no expert 'closed'" in capsys.readouterr().err
    assert main(["--expert", "refined", "--conditions", "2", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "grasping, refined expert:" in out and "| target | grasped |" in out and "missed:" in out


def _rows(specs, successes):
    return [{"condition_id": s.condition_id, "task": "grasping", "success": ok,
             "marker_xy": [s.target.x, s.target.y]} for s, ok in zip(specs, successes)]


def test_coverage_splits_a_policy_by_what_its_expert_grasps() -> None:
    from swim_demos.report import expert_coverage

    specs = sample_conditions("grasping", "test", n=4)
    missed = {specs[1].condition_id}
    table = expert_coverage(_rows(specs, [True, False, True, False]), specs, missed)
    total = {k: [sum(v[k][i] for v in table.values()) for i in (0, 1)] for k in ("expert grasps", "expert misses")}
    assert total == {"expert grasps": [2, 3], "expert misses": [0, 1]}
    assert table[specs[1].target.shape.value]["expert misses"][1] == 1
    # the same ids from another draw: the targets stand elsewhere, so the rows are refused
    other = sample_conditions("grasping", "test", n=4, seed=1)
    with pytest.raises(ValueError, match=r"result 1 \(grasping-test-0000\): its target is at .* another --seed"):
        expert_coverage(_rows(other, [True] * 4), specs, missed)
    with pytest.raises(ValueError, match="result 1: condition_id 'grasping-test-0099' is not one of the 4"):
        expert_coverage([{"condition_id": "grasping-test-0099", "success": True}], specs, missed)
    row = _rows(specs[:1], [True])[0]
    with pytest.raises(ValueError, match=r"result 1 \(grasping-test-0000\): needs success true/false, got None"):
        expert_coverage([{**row, "success": None}], specs, missed)
    with pytest.raises(ValueError, match=r"needs marker_xy \[x, y\] .* got 'here'"):
        expert_coverage([{**row, "marker_xy": "here"}], specs, missed)


def test_script_splits_an_eval_and_names_a_bad_one(tmp_path, capsys) -> None:
    import json

    main = load_script("expert_bound").main
    specs = sample_conditions("grasping", "test", n=2)
    good = tmp_path / "results.jsonl"
    good.write_text("".join(json.dumps(r) + "\n" for r in _rows(specs, [True, False])))
    assert main(["--expert", "canonical", "--conditions", "2", "--workers", "1", "--eval", str(good)]) == 0
    out = capsys.readouterr().out
    assert "test conditions of draw 0" in out and "| all | 1/2 | 0/0 |" in out, out
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"condition_id": "grasping-test-0000"}\nnot json\n')
    with pytest.raises(SystemExit):
        main(["--conditions", "2", "--eval", str(bad)])
    assert "bad.jsonl: line 2: not JSON" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--eval", str(tmp_path / "none.jsonl")])
    assert "none.jsonl: no such file" in capsys.readouterr().err
    # rows of another draw: refused, by the row and the reason
    assert main(["--expert", "canonical", "--conditions", "2", "--workers", "1", "--draw", "1", "--eval", str(good)]) == 2
    assert "another --seed than the bound's --draw" in capsys.readouterr().err


def test_a_saved_bound_splits_an_eval_without_planning_again(tmp_path, capsys) -> None:
    """``--json`` then ``--bound``: the same split, no expert run; a bound of another draw, expert or
    size, or a file that is no bound, is refused by name."""
    import json

    main = load_script("expert_bound").main
    specs = sample_conditions("grasping", "test", n=2)
    results = tmp_path / "results.jsonl"
    results.write_text("".join(json.dumps(r) + "\n" for r in _rows(specs, [True, True])))
    saved = tmp_path / "bound.json"
    args = ["--expert", "canonical", "--conditions", "2", "--workers", "1"]
    assert main([*args, "--json", str(saved), "--eval", str(results)]) == 0
    planned = capsys.readouterr().out
    assert main(["--bound", str(saved), "--eval", str(results)]) == 0
    reused = capsys.readouterr().out
    assert f"(saved in {saved})" in reused and " min (" not in reused
    assert planned.split("\n", 1)[1] == reused.split("\n", 1)[1]  # everything after the first line
    # a doctored bound (the expert missed condition 0000): the split follows the file, so it was read
    doctored = {**json.loads(saved.read_text()), "failed_ids": [specs[0].condition_id]}
    saved.write_text(json.dumps(doctored))
    assert main(["--bound", str(saved), "--eval", str(results)]) == 0
    assert "| all | 1/1 | 1/1 |" in capsys.readouterr().out
    for extra, want in ((["--draw", "1"], "measured with draw 0, not the --draw 1 asked for"),
                        (["--expert", "refined"], "measured with expert 'canonical', not the --expert 'refined'"),
                        (["--conditions", "3"], "measured with n 2, not the --conditions 3")):
        with pytest.raises(SystemExit):
            main(["--bound", str(saved), *extra])
        assert want in capsys.readouterr().err, extra
    old = tmp_path / "old.json"
    old.write_text(json.dumps({k: v for k, v in doctored.items() if k != "draw"}))
    with pytest.raises(SystemExit):
        main(["--bound", str(old)])
    assert "old.json: has no draw (written by an older version?" in capsys.readouterr().err
    for name, text in (("list.json", "[1, 2]"), ("text.json", "not json")):
        (tmp_path / name).write_text(text)
        with pytest.raises(SystemExit):
            main(["--bound", str(tmp_path / name)])
        assert f"{name}: not a bound written by --json" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--bound", str(tmp_path / "none.json")])
    assert "none.json: no such file" in capsys.readouterr().err
