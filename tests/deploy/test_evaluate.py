"""`swim-flow eval` end to end: a real (tiny, briefly trained) checkpoint rolled out on held-out
conditions; every row of the results is re-checked by replaying its command sequence."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
from policy_helpers import tiny_config  # noqa: E402

from spirob.instructions import HELDOUT_TEMPLATES  # noqa: E402
from spirob.scene import Task  # noqa: E402


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory, packing_demos):
    from swim_vla.train import train

    root = tmp_path_factory.mktemp("eval")
    res = train(tiny_config("swim_vla", **{"train.batch_size": 4}), root / "run", data_dir=packing_demos,
                steps=3, progress=False)
    return Path(res["policy"])


def test_eval_cli_writes_results_that_replay(tiny_policy, tmp_path):
    from spirob.env import SpiRobEnv
    from spirob.sampling import sample_conditions
    from spirob.success import evaluate

    out = tmp_path / "eval"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(tiny_policy),
                        "--out", str(out), "--task", "packing", "--conditions", "2", "--max-steps", "16",
                        "--phrasing", "heldout", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    specs = sample_conditions("packing", "test", n=2, phrasing="heldout")
    assert [row["condition_id"] for row in rows] == [s.condition_id for s in specs]
    assert [row["instruction"] for row in rows] == [s.instruction for s in specs]
    assert all(0 < row["steps"] <= 16 and row["queries"] == -(-row["steps"] // 8) for row in rows)
    n_ok = sum(row["success"] for row in rows)
    assert f"packing     {n_ok}/2" in r.stdout
    summary = (out / "summary.md").read_text()
    assert f"| packing | {n_ok} | 2 |" in summary
    per_template = {}  # the held-out wordings the two conditions drew, each with its own row
    for spec, row in zip(specs, rows):
        i = HELDOUT_TEMPLATES[Task.PACKING].index(next(t for t in HELDOUT_TEMPLATES[Task.PACKING]
                                                       if t.format(direction=spec.direction.value) == spec.instruction))
        c = per_template.setdefault(i, [0, 0])
        c[0] += row["success"]
        c[1] += 1
    for i, (ok, n) in per_template.items():
        assert f"| packing | heldout {i}: `{HELDOUT_TEMPLATES[Task.PACKING][i]}` | {ok} | {n} |" in summary, summary
    assert (out / "outcomes.png").stat().st_size > 1000
    # each row's U, replayed open-loop on a fresh plant, gets the verdict the row reports
    env = SpiRobEnv(render=False)
    for spec, row in zip(specs, rows):
        env.reset(spec)
        assert len(row["commands"]) == row["steps"]
        for command in row["commands"]:
            env.step(np.array(command))
        assert evaluate(spec, env.body_state()).success == row["success"]
    assert np.isfinite([row["policy_ms_per_query"] for row in rows]).all()


def test_eval_cli_rejects_a_missing_checkpoint(tmp_path):
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(tmp_path / "nope"),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no such checkpoint directory" in r.stderr


def test_eval_with_tries_replans_a_failed_rollout_and_says_pass_at_n(tiny_policy, tmp_path):
    from swim_deploy.evaluate import evaluate_policy

    single = evaluate_policy(tiny_policy, tmp_path / "one", ["packing"], conditions=2, max_steps=8, progress=False)
    scores = evaluate_policy(tiny_policy, tmp_path / "three", ["packing"], conditions=2, max_steps=8,
                             progress=False, tries=3)
    one = [json.loads(line) for line in (tmp_path / "one" / "results.jsonl").read_text().splitlines()]
    rows = [json.loads(line) for line in (tmp_path / "three" / "results.jsonl").read_text().splitlines()]
    for a, b in zip(one, rows):
        assert b["tries"][0] == a["success"]  # try 0 is the single-try rollout
        # a failed try is made again, up to 3; the first success ends it and is what the row reports
        assert b["tries"] == [False] * (len(b["tries"]) - 1) + [b["tries"][-1]] and len(b["tries"]) <= 3
        assert len(b["tries"]) == 3 or b["tries"][-1]
        assert b["success"] == any(b["tries"]) and b["queries_all_tries"] == len(b["tries"]) * 1
        if not b["success"]:
            assert b["commands"] == a["commands"]  # none succeeded: the single-try plan
    assert scores["packing"].successes >= single["packing"].successes
    assert "up to 3 virtual rollouts" in (tmp_path / "three" / "summary.md").read_text()
    assert "1 per condition" in (tmp_path / "one" / "summary.md").read_text()
    with pytest.raises(ValueError, match="tries must be >= 1"):
        evaluate_policy(tiny_policy, tmp_path / "none", ["packing"], conditions=1, tries=0, progress=False)


def test_eval_no_stop_runs_every_rollout_to_the_end_and_judges_it_there(tiny_policy, tmp_path):
    from spirob.env import SpiRobEnv
    from spirob.sampling import sample_conditions
    from spirob.success import evaluate

    out = tmp_path / "on"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(tiny_policy),
                        "--out", str(out), "--task", "packing", "--conditions", "2", "--max-steps", "12",
                        "--no-stop", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [row["steps"] for row in rows] == [12, 12] and [row["queries"] for row in rows] == [2, 2]  # 8 + 4
    assert all(row["steps_to_success"] in (None, 8, 12) for row in rows)
    env = SpiRobEnv(render=False)
    for spec, row in zip(sample_conditions("packing", "test", n=2), rows):
        env.reset(spec)
        for command in row["commands"]:
            env.step(np.array(command))
        assert evaluate(spec, env.body_state()).success == row["success"]  # judged where it ended
    summary = (out / "summary.md").read_text()
    assert "never stopped: every rollout runs 12 commands" in summary
    reached = sum(row["steps_to_success"] is not None for row in rows)
    assert f"| packing | {sum(row['success'] for row in rows)} | 2 |" in summary and f"| {reached} |" in summary


def test_summary_of_rollouts_that_went_on_counts_successes_reached_and_kept():
    from swim_deploy.evaluate import TaskScore, summary_table

    rows = [{"task": "grasping", "success": True, "steps_to_success": 24},
            {"task": "grasping", "success": False, "steps_to_success": 16},  # reached, then undone
            {"task": "grasping", "success": False, "steps_to_success": None},
            {"task": "grasping", "success": True, "steps_to_success": None}]  # complete only at the end
    table = summary_table({"grasping": TaskScore("grasping", 2, 4)}, "ckpt", "test", went_on=rows, max_steps=100)
    assert "| grasping | 2 | 4 | 50% | 2 | 1 of 2 |" in table.splitlines()
    assert "runs 100 commands" in table
    plain = summary_table({"grasping": TaskScore("grasping", 2, 4)}, "ckpt", "test")
    assert "| grasping | 2 | 4 | 50% |" in plain.splitlines() and "kept" not in plain


def test_shape_table_counts_success_per_shape_and_grasping_failures_by_wrap():
    from swim_deploy.evaluate import shape_table

    def row(task, shape, success, wrap=None):
        return {"task": task, "target_shape": shape, "success": success,
                "metrics": {} if wrap is None else {"wrap_deg": wrap}}

    rows = [row("packing", None, True),
            row("grasping", "pentagram", True, 300.0), row("grasping", "pentagram", False, 0.0),
            row("grasping", "pentagram", False, 150.0), row("grasping", "pentagram", False, 250.0),
            row("grasping", "pentagram", False, 200.0), row("grasping", "cylinder", False, 0.5),
            row("reaching", "cylinder", False), row("reaching", "cylinder", True)]
    table = shape_table(rows)
    lines = table.splitlines()
    assert "failed: no wrap | failed: stalled 1-200 deg | failed: past 200 deg" in lines[2]
    assert "| grasping | pentagram | 1 | 5 | 20% | 1 | 1 | 2 |" in lines  # 200 deg counts as past 200
    assert "| grasping | cylinder | 0 | 1 | 0% | 1 | 0 | 0 |" in lines
    assert "| reaching | cylinder | 1 | 2 | 50% | - | - | - |" in lines
    assert not any("packing" in line for line in lines)  # no target, no row
    # rows in task order (packing, reaching, grasping), then by shape
    body = [line.split(" | ")[0:2] for line in lines[4:]]
    assert body == [["| reaching", "cylinder"], ["| grasping", "cylinder"], ["| grasping", "pentagram"]]
    assert shape_table([row("packing", None, True)]) == ""


def test_eval_summary_breaks_grasping_down_per_target_shape(tiny_policy, tmp_path):
    from spirob.sampling import sample_conditions
    from spirob.scene import SHAPE_NAMES
    from swim_deploy.evaluate import evaluate_policy

    scores = evaluate_policy(tiny_policy, tmp_path, ["grasping"], conditions=2, max_steps=8, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    specs = sample_conditions("grasping", "test", n=2)
    assert [r["target_shape"] for r in rows] == [SHAPE_NAMES[s.target.shape] for s in specs]
    summary = (tmp_path / "summary.md").read_text()
    assert "## Per target shape" in summary
    shape_rows = [line for line in summary.splitlines() if line.startswith("| grasping | ") and "`" not in line
                  and line.split(" | ")[1] in SHAPE_NAMES.values()]
    assert sum(int(line.split(" | ")[3]) for line in shape_rows) == 2
    assert sum(int(line.split(" | ")[2]) for line in shape_rows) == scores["grasping"].successes


def test_eval_ensemble_queries_every_step_and_says_how_it_executed(tiny_policy, tmp_path):
    out = tmp_path / "ens"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(tiny_policy),
                        "--out", str(out), "--task", "packing", "--conditions", "1", "--max-steps", "6",
                        "--execute", "1", "--ensemble", "0.01", "--judge-every", "8", "--no-stop", "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (row,) = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert row["steps"] == 6 and row["queries"] == 6
    summary = (out / "summary.md").read_text()
    assert ("K = 1 commands; temporal ensemble of the chunks, decay m = 0.01; completion judged every 8 steps"
            in summary)
    plain = tmp_path / "plain"
    evaluate_args = ["--task", "packing", "--conditions", "1", "--max-steps", "6", "--no-progress"]
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(tiny_policy),
                        "--out", str(plain), *evaluate_args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "K = 8 commands; the newest chunk only; completion judged at each query's end" in (
        plain / "summary.md").read_text()
    for bad in ("-1", "nan", "x"):
        r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(tiny_policy),
                            "--out", str(tmp_path / "bad"), "--ensemble", bad], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2 and "--ensemble" in r.stderr and "number" in r.stderr, r.stderr
