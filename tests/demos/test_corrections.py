"""Corrective demonstrations (``swim_demos.corrections``): the experts plan on from a prefix, and a
policy's failed rollouts become verified episodes that start where the policy left the body."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
from policy_helpers import tiny_config  # noqa: E402

from swim_demos import format as fmt  # noqa: E402
from swim_demos.dataset import DemoDataset  # noqa: E402
from swim_demos.experts.search import CONTINUATION_BLEND, continue_after, rollout  # noqa: E402


def _train_spec(task: str, i: int = 0):
    from spirob.sampling import sample_conditions

    return sample_conditions(task, "train", n=i + 1)[i]


def test_continue_after_keeps_the_prefix_and_blends_into_the_tail() -> None:
    prefix = np.array([[0.10, 0.00], [0.12, 0.02]])
    tail = np.full((6, 2), [0.0, 0.08])
    seq = continue_after(prefix, tail)
    assert seq.shape == (8, 2)
    np.testing.assert_array_equal(seq[:2], prefix)
    w = np.arange(1, CONTINUATION_BLEND + 1) / (CONTINUATION_BLEND + 1)
    np.testing.assert_allclose(seq[2:2 + CONTINUATION_BLEND], (1 - w)[:, None] * prefix[-1] + w[:, None] * tail[0])
    np.testing.assert_array_equal(seq[2 + CONTINUATION_BLEND:], tail[CONTINUATION_BLEND:])


def test_a_success_inside_the_prefix_is_not_accepted() -> None:
    """``rollout(start=t)`` neither scores nor accepts steps of the fixed prefix: a packing
    sequence that succeeds and is then released passes from step 0 but not once it is a prefix."""
    from swim_demos import sim
    from swim_demos.experts.base import get_expert

    spec = _train_spec("packing")
    done = get_expert("packing").plan(spec, np.random.default_rng(0), n=1)[0]
    seq = np.concatenate([done, np.zeros((15, 2), np.float32)])  # then let go
    env = sim.physics_env()
    ok, _, _ = rollout(env, spec, seq, lambda r: 0.0, early_stop=True, hold=2)
    assert ok is not None and len(ok) <= len(done) + 2
    late, _, _ = rollout(env, spec, seq, lambda r: 0.0, early_stop=True, hold=2, start=len(done))
    assert late is None


@pytest.mark.parametrize("task", ["packing", "grasping"])
def test_the_expert_plans_on_from_a_wrong_prefix(task: str) -> None:
    """Bent the wrong way for 8 steps, the expert's sequence starts with exactly those 8 commands
    and still succeeds when replayed from reset."""
    from swim_demos import sim
    from swim_demos.experts.base import get_expert

    spec = _train_spec(task)
    wrong = 1 if (task == "packing" and spec.direction.value == "left") else 0
    if task == "grasping":
        from swim_demos.experts import quasistatic as qsm

        wrong = 1 if qsm.target_side_gaps(spec.target)[1] > 0 else 0  # pull away from the target
    prefix = np.zeros((8, 2))
    prefix[:, wrong] = np.linspace(0.01, 0.06, 8)
    seq = get_expert(task).plan(spec, np.random.default_rng(1), n=1, prefix=prefix)[0]
    assert len(seq) > len(prefix)
    np.testing.assert_allclose(seq[:8], prefix, atol=1e-7)
    assert sim.rollout(spec, seq).success


# ----- end to end ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grasp_source(tmp_path_factory) -> Path:
    """A real (tiny) grasping dataset: one training condition, one expert episode."""
    from swim_demos.generate import GenerateConfig, generate

    out = tmp_path_factory.mktemp("demos") / "grasping"
    generate(GenerateConfig(out=str(out), tasks=("grasping",), conditions=1, workers=1, n_per_condition=1,
                            progress=False))
    return out


@pytest.fixture(scope="module")
def weak_policy(tmp_path_factory, grasp_source) -> Path:
    """Three training steps: it fails grasping, so there is something to correct."""
    from swim_vla.train import train

    res = train(tiny_config("swim_vla", **{"train.batch_size": 4}), tmp_path_factory.mktemp("pol") / "run",
                data_dir=grasp_source, steps=3, progress=False)
    return Path(res["policy"])


@pytest.mark.slow
@pytest.mark.ci
def test_corrections_start_where_the_policy_left_the_body_and_replay(grasp_source, weak_policy, tmp_path) -> None:
    from spirob.scene import SceneSpec
    from swim_demos import sim
    from swim_demos.corrections import CorrectConfig, correct, rollout_seed
    from swim_deploy.virtual_rollout import virtual_rollout
    from swim_vla.policy import Policy

    src_index = (grasp_source / fmt.EPISODES).read_bytes()
    out = tmp_path / "corrected"
    cfg = CorrectConfig(source=str(grasp_source), policy=str(weak_policy), out=str(out), tasks=("grasping",),
                        branch_steps=(8, 16), policy_seeds=(0,), workers=1, progress=False)
    run = correct(cfg)
    row = run["per_task"]["grasping"]
    assert row["policy_rollouts"] == 1 and row["policy_successes"] == 0
    assert row["planned"] == 2 and 1 <= row["recorded"] <= 2
    assert (grasp_source / fmt.EPISODES).read_bytes() == src_index  # the source is never touched

    ds = DemoDataset(out)
    corr = [(ep, e) for ep, e in enumerate(ds.episodes) if "correction" in e]
    assert len(ds.episodes) == 1 + row["recorded"] and len(corr) == row["recorded"]
    stats = json.loads((out / fmt.STATS).read_text())  # more trajectories, the same one condition
    assert stats["conditions_per_task"] == {"grasping": 1}
    assert stats["episodes_per_task"] == {"grasping": 1 + row["recorded"]}
    from swim_demos.report import summary_table

    table = summary_table(ds, json.loads((out / fmt.MANIFEST).read_text()), [])
    assert "| grasping | 1 | 0 | 0 (1) | 1 |" in table  # the expert's own slot and trajectory
    assert f"| {run['policy_sha1'][:8]} | grasping | 1 | 0/1 | 2 | {row['recorded']} | 0 | {row['steps']} |" in table
    meta = json.loads((out / corr[0][1]["path"]).parent.joinpath(fmt.CONDITION_META).read_text())
    spec = SceneSpec.from_dict(meta["spec"])
    pol = Policy.load(weak_policy)
    executed = virtual_rollout(pol, spec, seed=rollout_seed(0, spec.condition_id, 0)).commands
    env = sim.make_env(render=False)
    for (ep, e), whole in zip(corr, meta["commands"]):
        t = e["start_step"]
        whole = np.asarray(whole, np.float32)
        np.testing.assert_allclose(whole[:t], executed[:t], atol=1e-6)  # the policy's own prefix
        np.testing.assert_array_equal(ds.episode_arrays(ep)["commands"], whole[t:])  # then the expert's
        obs = sim.reset(env, spec)
        for k in range(t):
            before, obs = obs, sim.step(env, whole[k])
        first = ds[ds._starts[ep]]
        np.testing.assert_allclose(first["tendons"], obs.tendons, atol=1e-6)  # recorded where it was
        np.testing.assert_allclose(first["prev_tendons"], before.tendons, atol=1e-6)
        np.testing.assert_allclose(first["prev_command"], whole[t - 1])
        assert first["step"] == t
        for k in range(t, len(whole)):
            sim.step(env, whole[k])
        assert sim.evaluate(env, spec).success
    assert ds.sample_steps()[ds._starts[corr[0][0]]] == corr[0][1]["start_step"]

    index = (out / fmt.EPISODES).read_bytes()
    again = correct(cfg)  # resume: nothing left to do, nothing duplicated
    assert again["conditions_this_run"] == 0 and (out / fmt.EPISODES).read_bytes() == index
    with pytest.raises(fmt.DatasetFormatError, match="was made with"):
        correct(CorrectConfig(source=str(grasp_source), policy=str(weak_policy), out=str(out),
                              tasks=("grasping",), branch_steps=(8,), workers=1, progress=False))


SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "swim_vla"


@pytest.mark.slow
@pytest.mark.ci
def test_kept_successes_are_the_policys_own_rollouts_recorded_whole(grasp_source, tmp_path) -> None:
    """With ``keep_successes`` and no branch steps a round records exactly the rollouts that
    succeeded, from reset, with the policy's commands, and each replays to a grasp. The shipped
    checkpoint grasps this training condition with some of these seeds (2 of 4 when written)."""
    from spirob.scene import SceneSpec
    from swim_demos import sim
    from swim_demos.corrections import CorrectConfig, correct, format_summary, rollout_seed
    from swim_deploy.virtual_rollout import virtual_rollout
    from swim_vla.policy import Policy

    out = tmp_path / "kept"
    seeds = (0, 1, 2, 3)
    run = correct(CorrectConfig(source=str(grasp_source), policy=str(SHIPPED), out=str(out), tasks=("grasping",),
                                branch_steps=(), policy_seeds=seeds, keep_successes=True, workers=1,
                                progress=False))
    row = run["per_task"]["grasping"]
    assert row["planned"] == 0 and run["expert_rollouts_this_run"] == 0  # no expert in this round
    assert row["policy_successes"] >= 1, row  # else the test shows nothing
    assert row["kept"] == row["recorded"] == row["policy_successes"]
    assert " own " in format_summary(run).splitlines()[1]

    ds = DemoDataset(out)
    kept = [(ep, e) for ep, e in enumerate(ds.episodes) if "correction" in e]
    assert len(kept) == row["kept"] and len(ds.episodes) == 1 + row["kept"]
    pol = Policy.load(SHIPPED)
    spec = SceneSpec.from_dict(kept[0][1]["spec"])
    env = sim.make_env(render=False)
    for ep, e in kept:
        c = e["correction"]
        assert e["start_step"] == 0 and c["policy_success"] is True and c["branch_step"] == 0
        assert c["policy_rollout_seed"] == rollout_seed(0, spec.condition_id, c["policy_seed"])
        executed = virtual_rollout(pol, spec, seed=c["policy_rollout_seed"]).commands
        commands = ds.episode_arrays(ep)["commands"]
        np.testing.assert_allclose(commands, executed, atol=1e-6)  # the policy's rollout, whole
        first = ds[ds._starts[ep]]
        assert first["step"] == 0 and not np.any(first["prev_command"])
        np.testing.assert_allclose(first["tendons"], sim.reset(env, spec).tendons, atol=1e-6)
        assert sim.rollout(spec, commands).success
    from swim_demos.report import summary_table

    table = summary_table(ds, json.loads((out / fmt.MANIFEST).read_text()), [])
    assert (f"| {run['policy_sha1'][:8]} | grasping | 1 | {row['policy_successes']}/4 | 0 | {row['kept']} | "
            f"{row['kept']} | {row['steps']} |") in table


def test_bad_correction_settings_and_entries_name_the_problem(grasp_source, tmp_path, capsys) -> None:
    from swim_demos.cli import main
    from swim_demos.corrections import CorrectConfig

    with pytest.raises(ValueError, match="out: must differ from source"):
        CorrectConfig(source=str(grasp_source), policy="p", out=str(grasp_source)).validate()
    with pytest.raises(ValueError, match="branch_steps"):
        CorrectConfig(source="a", policy="p", out="b", branch_steps=(0, 8)).validate()
    with pytest.raises(ValueError, match="branch_steps: none given and keep_successes is off"):
        CorrectConfig(source="a", policy="p", out="b", branch_steps=()).validate()
    CorrectConfig(source="a", policy="p", out="b", branch_steps=(), keep_successes=True).validate()
    assert main(["demos", "correct", "--source", "a", "--policy", "p", "--out", "b", "--no-branch"]) == 2
    assert "nothing would be recorded" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["demos", "correct", "--source", "a", "--policy", "p", "--out", "b", "--branch-steps", "8,x"])
    assert "--branch-steps" in capsys.readouterr().err
    assert main(["demos", "correct", "--source", str(grasp_source), "--policy", str(tmp_path / "none"),
                 "--out", str(tmp_path / "o")]) == 2
    assert "is not a checkpoint directory" in capsys.readouterr().err

    # an index entry that starts late but does not say what came before is refused, by line
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(grasp_source, bad)
    lines = (bad / fmt.EPISODES).read_text().splitlines()
    e = json.loads(lines[0])
    e["start_step"] = 8
    (bad / fmt.EPISODES).write_text(json.dumps(e) + "\n")
    with pytest.raises(fmt.DatasetFormatError, match="episode 1: starts at step 8 and needs start_command"):
        DemoDataset(bad)
    e["start_step"] = -1
    (bad / fmt.EPISODES).write_text(json.dumps(e) + "\n")
    with pytest.raises(fmt.DatasetFormatError, match="start_step must be an integer >= 0"):
        DemoDataset(bad)


def test_a_second_round_summarises_its_own_corrections_and_the_report_lists_each_round() -> None:
    """A dataset corrected again links the first round's corrections from its source: the run's
    summary counts only its own policy's, and the report has one row per round and task."""
    from swim_demos.corrections import correction_id, correction_policies, format_summary, summarize

    def meta(task: str, ok: list[bool], planned: int, lengths: list[int]) -> dict:
        return {"task": task, "source_condition": "c", "rollouts": [{"success": s} for s in ok],
                "planned": planned, "recorded": len(lengths), "episodes": [{"length": n} for n in lengths]}

    first, second = "a" * 40, "b" * 40
    done = {"g-1": {"task": "grasping", "episodes": []},  # a source condition
            correction_id("g-1", first): meta("grasping", [False, True], 3, [30, 20]),
            correction_id("g-2", first): meta("grasping", [False, False], 5, [10]),
            correction_id("g-1", second): meta("grasping", [True], 0, [])}
    assert correction_policies(done) == ["aaaaaaaa", "bbbbbbbb"]
    run = summarize(done, [{"expert_rollouts": 4}], 60.0, second)
    assert run["per_task"] == {"grasping": {"conditions": 1, "policy_rollouts": 1, "policy_successes": 1,
                                            "planned": 0, "recorded": 0, "kept": 0, "steps": 0}}
    assert format_summary(run).splitlines()[0] == "corrections from policy bbbbbbbb:"
    both = summarize(done, [], 0.0)["per_task"]["grasping"]
    assert (both["conditions"], both["policy_successes"], both["planned"], both["steps"]) == (3, 2, 8, 60)
    older = summarize(done, [], 0.0, "aaaaaaaa")["per_task"]["grasping"]
    assert (older["conditions"], older["policy_rollouts"], older["recorded"]) == (2, 4, 3)
