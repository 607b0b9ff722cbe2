"""`swim-flow benchmark sim` end to end on a tiny scale: two methods trained on the same data with
the same budget, evaluated with both phrasings, the table matching the per-condition results, and
a second run resuming (no retraining, no re-evaluation)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
from policy_helpers import tiny_config  # noqa: E402


@pytest.fixture(scope="module")
def setup(tmp_path_factory, packing_demos):
    root = tmp_path_factory.mktemp("bench")
    (root / "demos").symlink_to(packing_demos, target_is_directory=True)
    configs = root / "configs"
    configs.mkdir()
    for m in ("swim_vla", "openvla_oft"):
        extra = {"locator.enabled": True, "locator.image_size": 32, "locator.channels": 8} if m == "openvla_oft" else {}
        tiny_config(m, **{"train.batch_size": 4, "train.checkpoint_every": 2}, **extra).save_yaml(configs / f"{m}.yaml")
    return root


def _bench(root: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "sim", "--data", str(root / "demos"),
                           "--out", str(root / "out"), "--configs", str(root / "configs"), "--steps", "3",
                           "--method", "swim_vla", "--method", "openvla_oft", "--task", "packing", "--task", "reaching",
                           "--conditions", "1", "--no-progress", *extra], capture_output=True, text=True, timeout=600)


def test_benchmark_trains_evaluates_tabulates_and_resumes(setup):
    r = _bench(setup)
    assert r.returncode == 0, r.stderr[-2000:]
    out = setup / "out"
    table = (out / "table.md").read_text()
    data = json.loads((out / "table.json").read_text())
    assert [m["method"] for m in data["methods"]] == ["SWIM-VLA", "OpenVLA-OFT"]
    for m in data["methods"]:
        assert m["steps"] == 3 and m["train_minutes"] > 0 and m["samples_per_s"] > 0 and m["query_ms_p50"] > 0
        for ph in ("train", "heldout"):
            rows = [json.loads(ln) for ln in (out / m["key"] / f"eval_{ph}" / "results.jsonl").read_text().splitlines()]
            for task in ("packing", "reaching"):
                k = sum(r["success"] for r in rows if r["task"] == task)
                assert m["scores"][ph][task] == [k, 1]
            held = [r["instruction"] for r in rows]
            if ph == "heldout":  # the held-out wording really differs from the training wording
                train_rows = (out / m["key"] / "eval_train" / "results.jsonl").read_text()
                assert all(h not in train_rows for h in held)
    assert "| SWIM-VLA |" in table and "100 / 96" in table and "OpenVLA-OFT" in table and "90 / 72" in table
    assert data["dataset_fingerprint"] and data["dataset_fingerprint"] in table
    assert (out / "success.png").stat().st_size > 5000
    policy = out / "swim_vla" / "train" / "policy" / "model.safetensors"
    results = out / "openvla_oft" / "eval_heldout" / "results.jsonl"
    stamps = (policy.stat().st_mtime_ns, results.stat().st_mtime_ns)
    again = _bench(setup)
    assert again.returncode == 0, again.stderr[-2000:]
    assert (policy.stat().st_mtime_ns, results.stat().st_mtime_ns) == stamps  # nothing retrained or re-evaluated
    assert (out / "table.md").read_text() == table
    fewer = subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "sim", "--data", str(setup / "demos"),
                            "--out", str(out), "--configs", str(setup / "configs"), "--steps", "2",
                            "--method", "swim_vla", "--no-progress"], capture_output=True, text=True, timeout=120)
    assert fewer.returncode == 2 and "was trained for 3 steps, more than --steps 2" in fewer.stderr


def test_take_evaluates_a_given_checkpoint_and_bad_take_is_refused(setup, tmp_path):
    ckpt = setup / "out" / "openvla_oft" / "train" / "policy"
    if not ckpt.is_dir():
        pytest.skip("needs the first test's training run")
    def take(*extra: str) -> subprocess.CompletedProcess:  # --data: the dataset it was trained on, unless extra says
        return subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "sim", "--out", str(tmp_path / "o"),
                               "--data", str(setup / "demos"),
                               "--method", "openvla_oft", "--take", f"openvla_oft={ckpt}", "--task", "packing",
                               "--conditions", "1", "--phrasing", "train", "--no-progress", *extra],
                              capture_output=True, text=True, timeout=300)

    r = take("--configs", str(setup / "configs"), "--steps", "3")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "OpenVLA-OFT (taken)" in r.stdout
    # a checkpoint of another recipe or budget does not stand in for training the method's config
    other_recipe = take("--steps", "3")  # configs/policy/openvla_oft.yaml is the full-size recipe
    assert other_recipe.returncode == 2 and "trained with another recipe than configs/policy/openvla_oft.yaml" \
        in other_recipe.stderr and "keys differ: " in other_recipe.stderr
    other_budget = take("--configs", str(setup / "configs"))
    other = tmp_path / "other_demos"  # a dataset whose episode index differs: another fingerprint
    other.mkdir()
    (other / "episodes.jsonl").write_text((setup / "demos" / "episodes.jsonl").read_text().splitlines()[0] + "\n")
    other_data = take("--configs", str(setup / "configs"), "--steps", "3", "--data", str(other))
    assert other_data.returncode == 2 and f"not on --data {other}" in other_data.stderr, other_data.stderr[-500:]
    assert other_budget.returncode == 2 and "trained for 3 steps, not --steps 20000" in other_budget.stderr
    bad = subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "sim", "--take", "swim_vla"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "expected METHOD=CHECKPOINT_DIR" in bad.stderr
    nodir = subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "sim", "--out", str(tmp_path / "p"),
                            "--method", "openvla_oft", "--take", f"openvla_oft={tmp_path / 'nope'}"],
                           capture_output=True, text=True, timeout=60)
    assert nodir.returncode == 2 and "no such checkpoint directory" in nodir.stderr
    other = subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "sim", "--out", str(tmp_path / "q"),
                            "--data", str(setup / "demos"), "--method", "swim_vla", "--take", f"swim_vla={ckpt}"],
                           capture_output=True, text=True, timeout=60)
    assert other.returncode == 2 and "that checkpoint is 'OpenVLA-OFT', not 'SWIM-VLA'" in other.stderr


def test_chunk_side_and_wanted_side():
    import numpy as np

    from spirob.sampling import get_condition
    from swim_deploy.grounding import chunk_side, wanted_side

    assert chunk_side(np.array([[0.15, 0.0]] * 3)) == 1 and chunk_side(np.array([[0.0, 0.1]] * 3)) == -1
    assert chunk_side(np.array([[0.05, 0.05]] * 3)) == 0
    spec = get_condition("reaching", "test", 0)
    assert wanted_side(spec) == (1 if spec.target.y > 0 else -1)
    pack = get_condition("packing", "test", 0)
    assert wanted_side(pack) == (1 if pack.direction.value == "left" else -1)


def test_grounding_report_matches_direct_policy_queries(setup, tmp_path):
    import numpy as np

    from spirob.env import SpiRobEnv
    from spirob.sampling import sample_conditions
    from swim_deploy.grounding import chunk_side
    from swim_vla.policy import Policy

    ckpt = setup / "out" / "openvla_oft" / "train" / "policy"
    if not ckpt.is_dir():
        pytest.skip("needs the first test's training run")
    evals = setup / "out" / "openvla_oft" / "eval_train" / "results.jsonl"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "grounding", "--policy", str(ckpt),
                        "--out", str(tmp_path / "g"), "--task", "reaching", "--conditions", "2", "--eval", str(evals),
                        "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(ln) for ln in (tmp_path / "g" / "grounding.jsonl").read_text().splitlines()]
    specs = sample_conditions("reaching", "test", n=2)
    assert [row["condition_id"] for row in rows] == [s.condition_id for s in specs]
    pol, env = Policy.load(ckpt), SpiRobEnv()
    for row, spec in zip(rows, specs):
        obs = env.reset(spec)
        assert row["chosen"] == chunk_side(pol.predict(obs.image, spec.instruction, obs.tendon_lengths, seed=0).commands)
        assert row["renamed_chosen"] is None or row["renamed_to"] and row["renamed_to"] != spec.target.name
        # the locator's own target estimate, and its error against the target's true image position
        est = pol.locate(obs.image, spec.instruction, obs.tendon_lengths)
        true = env.project(np.array([[spec.target.x, spec.target.y]]), z=spec.target.height)[0]
        assert row["located_px"] == pytest.approx(float(np.linalg.norm((est - true) * 256)), rel=1e-4)
        # its side, judged in the image: which way of the axis's column the +y half of the table lies
        axis_u = env.project(np.array([[spec.target.x, 0.0]]), z=spec.target.height)[0, 0]
        left_u = env.project(np.array([[spec.target.x, 0.1]]), z=spec.target.height)[0, 0]
        assert row["located_side"] == int(np.sign((est[0] - axis_u) * (left_u - axis_u)))
    assert rows[0]["success"] is not None  # condition 0 was in the joined evaluation
    assert rows[1]["success"] is None  # condition 1 was not (that evaluation ran 1 condition)
    assert "| reaching |" in r.stdout and "estimate on the target's side" in (tmp_path / "g" / "grounding.md").read_text()
    env.close()


def test_grounding_flips_the_packing_direction_and_records_the_start_bend(setup, tmp_path):
    import numpy as np

    from spirob.env import SpiRobEnv
    from spirob.sampling import sample_conditions
    from swim_deploy.grounding import chunk_side
    from swim_vla.policy import Policy

    ckpt = setup / "out" / "swim_vla" / "train" / "policy"
    if not ckpt.is_dir():
        pytest.skip("needs the first test's training run")
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "benchmark", "grounding", "--policy", str(ckpt),
                        "--out", str(tmp_path / "g"), "--task", "packing", "--conditions", "3", "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(ln) for ln in (tmp_path / "g" / "grounding.jsonl").read_text().splitlines()]
    specs = sample_conditions("packing", "test", n=3)
    pol, env = Policy.load(ckpt), SpiRobEnv()
    for row, spec in zip(rows, specs):
        asked = spec.direction.value
        other = "right" if asked == "left" else "left"
        assert asked in spec.instruction and row["renamed_to"] == other
        obs = env.reset(spec)
        flipped = pol.predict(obs.image, spec.instruction.replace(asked, other), obs.tendon_lengths, seed=0).commands
        assert row["renamed_chosen"] == chunk_side(flipped)
        assert row["start_bend"] == int(np.sign(sum(spec.robot.reset_joints))) != 0
    env.close()
    report = (tmp_path / "g" / "grounding.md").read_text()
    assert "first chunk bends with the start bend" in report
    n = sum(1 for s in specs if np.sign(sum(s.robot.reset_joints)) == (1 if s.direction.value == "left" else -1))
    assert (f"| towards the asked side | {n} |" in report) if n else ("towards the asked side" not in report)
