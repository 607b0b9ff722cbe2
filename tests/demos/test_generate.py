"""End-to-end generation on the real SpiRob world: success, distinctness, alignment, determinism,
resume after a real kill. Each generation is a few conditions (seconds)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swim_demos import format as fmt
from swim_demos.dataset import DemoDataset
from swim_demos.experts.base import ExpertUnavailable, get_expert, min_distance, min_pairwise_distance
from swim_demos.generate import GenerateConfig, generate
from swim_demos.writer import completed_conditions

N_COND = 2


def _available(task: str) -> bool:
    try:
        get_expert(task)
        return True
    except ExpertUnavailable:
        return False


TASKS = [pytest.param(t, marks=pytest.mark.skipif(not _available(t), reason=f"no {t} expert yet"))
         for t in ("packing", "reaching", "grasping")]


@pytest.fixture(scope="module")
def packing_ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demos") / "packing"
    generate(GenerateConfig(out=str(out), tasks=("packing",), conditions=3, workers=2, seed=7, progress=False))
    return out


def _check_task_dataset(root: Path, task: str, n_cond: int) -> None:
    from spirob.scene import SceneSpec
    from swim_demos import sim

    ds = DemoDataset(root)
    conds = completed_conditions(root)
    assert len(conds) == n_cond and all(m["status"] == "ok" for m in conds.values())
    assert len(ds.episodes) == 4 * n_cond
    env = sim.physics_env()
    tmin, tmax = sim.torque_range()
    for cid, meta in conds.items():
        spec = SceneSpec.from_dict(meta["spec"])
        eps = [i for i, e in enumerate(ds.episodes) if e["condition_id"] == cid]
        assert len(eps) == 4
        cmds = [ds.episode_arrays(i)["commands"] for i in eps]
        # 4 distinct command sequences, as the expert contract demands
        assert min_pairwise_distance(cmds) >= min_distance(tmax, tmin)
        for i, c in zip(eps, cmds):
            assert ds.episodes[i]["success"] is True
            # independent re-check: replay the stored commands without rendering
            res = sim.rollout(spec, c, env)
            assert res.success, f"{cid} ep{ds.episodes[i]['index_in_condition']}: {res.reason}"


@pytest.mark.parametrize("task", TASKS)
def test_end_to_end_all_episodes_succeed(task: str, packing_ds: Path, tmp_path: Path) -> None:
    root = packing_ds if task == "packing" else tmp_path / task
    if task != "packing":
        generate(GenerateConfig(out=str(root), tasks=(task,), conditions=N_COND, workers=2, progress=False))
    _check_task_dataset(root, task, 3 if task == "packing" else N_COND)


def test_sample_alignment_matches_the_world(packing_ds: Path) -> None:
    """The frame/tendons/anchors of step t are the state before command t; anchors are on the body."""
    from spirob.scene import SceneSpec
    from swim_demos import sim

    ds = DemoDataset(packing_ds)
    e = ds.episodes[1]
    spec = SceneSpec.from_dict(json.loads((packing_ds / e["path"]).parent.joinpath("condition.json").read_text())["spec"])
    env = sim.make_env(render=True)
    obs = sim.reset(env, spec)
    cmds = ds.episode_arrays(1)["commands"]
    start = e["length"] * 0 + ds._starts[1]
    for t in range(e["length"]):
        s = ds[start + t]
        np.testing.assert_allclose(s["anchors"], obs.anchors, atol=1e-5)
        np.testing.assert_allclose(s["tendons"], obs.tendons, atol=1e-6)
        np.testing.assert_array_equal(s["actions"][0], cmds[t])
        n_valid = min(ds.horizon, e["length"] - t)
        np.testing.assert_array_equal(s["actions"][:n_valid], cmds[t:t + n_valid])
        assert not s["action_mask"][n_valid:].any()
        if t in (0, e["length"] // 2, e["length"] - 1):
            assert np.abs(s["image"].astype(int) - obs.image.astype(int)).max() <= 2
            # the proximal anchors (wide units) land on bright robot pixels, not the grey table
            table = np.median(s["image"].reshape(-1, 3).astype(float).mean(axis=1))
            for a in s["anchors"][:2]:
                u, v = (a * 256).astype(int)
                patch = s["image"][max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].astype(float).mean(axis=2)
                assert patch.max() > table + 40, f"anchor {a} at step {t} is not on the body"
        obs = sim.step(env, cmds[t])
    env.close()


def test_deterministic_for_a_seed_regardless_of_workers(packing_ds: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    generate(GenerateConfig(out=str(again), tasks=("packing",), conditions=3, workers=1, seed=7, progress=False))
    assert DemoDataset(again).fingerprint == DemoDataset(packing_ds).fingerprint
    assert (again / fmt.EPISODES).read_text() == (packing_ds / fmt.EPISODES).read_text()
    other = tmp_path / "other"
    generate(GenerateConfig(out=str(other), tasks=("packing",), conditions=1, workers=1, seed=8, progress=False))
    a = DemoDataset(other).episode_arrays(0)["commands"]
    b = DemoDataset(packing_ds).episode_arrays(0)["commands"]
    assert a.shape != b.shape or not np.array_equal(a, b)


def test_resume_after_kill_loses_and_duplicates_nothing(packing_ds: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "swim_demos.cli", "demos", "generate", "--out", str(out),
           "--task", "packing", "--conditions", "3", "--workers", "2", "--seed", "7", "--no-progress"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            cdir = out / fmt.CONDITIONS
            if cdir.is_dir() and any(not p.name.startswith(".") for p in cdir.iterdir()):
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"generation ended before it could be killed: {proc.stderr.read()}"
        os.killpg(proc.pid, signal.SIGKILL)  # the whole group: parent and its workers
    finally:
        proc.wait(timeout=30)
    done_before = completed_conditions(out)
    assert 1 <= len(done_before) < 3
    assert not (out / fmt.EPISODES).exists()  # the index is only written at the end
    with pytest.raises(fmt.DatasetFormatError, match="episodes.jsonl"):
        DemoDataset(out)
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    ds = DemoDataset(out)
    ids = [e["episode_id"] for e in ds.episodes]
    assert len(ids) == len(set(ids)) == 12
    assert ds.fingerprint == DemoDataset(packing_ds).fingerprint
    assert not list((out / fmt.CONDITIONS).glob(".tmp-*"))
    manifest = json.loads((out / fmt.MANIFEST).read_text())
    assert manifest["status"] == "complete" and manifest["n_episodes"] == 12


def test_resume_with_other_settings_is_refused(packing_ds: Path) -> None:
    with pytest.raises(fmt.DatasetFormatError, match="manifest.json"):
        generate(GenerateConfig(out=str(packing_ds), tasks=("packing",), conditions=3, seed=99, progress=False))


def test_runs_record_their_software_and_a_resume_on_other_software_warns(packing_ds: Path, tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture) -> None:
    import shutil

    import mujoco

    from swim_demos.provenance import software_versions

    manifest = json.loads((packing_ds / fmt.MANIFEST).read_text())
    assert manifest["runs"][0]["software"] == software_versions()
    assert manifest["runs"][0]["software"]["mujoco"] == mujoco.__version__
    copy = tmp_path / "copy"
    shutil.copytree(packing_ds, copy)
    manifest["runs"][0]["software"]["mujoco"] = "3.3.7"  # as if generated on another machine
    (copy / fmt.MANIFEST).write_text(json.dumps(manifest))
    capsys.readouterr()
    generate(GenerateConfig(out=str(copy), tasks=("packing",), conditions=3, workers=2, seed=7, progress=False))
    err = capsys.readouterr().err
    assert f"other software (mujoco 3.3.7 -> {mujoco.__version__})" in err, err
    again = json.loads((copy / fmt.MANIFEST).read_text())
    assert [r["software"]["mujoco"] for r in again["runs"]] == ["3.3.7", mujoco.__version__]
    assert again["fingerprint"] == json.loads((packing_ds / fmt.MANIFEST).read_text())["fingerprint"]


def test_cli_stats_and_report(packing_ds: Path, tmp_path: Path) -> None:
    from swim_demos.cli import main

    assert main(["demos", "stats", str(packing_ds)]) == 0
    stats = json.loads((packing_ds / fmt.STATS).read_text())
    assert stats["episodes_per_task"] == {"packing": 12}
    rep = tmp_path / "rep"
    assert main(["demos", "report", str(packing_ds), "--out", str(rep), "--test-conditions", "2"]) == 0
    assert (rep / "contact_sheet.png").stat().st_size > 10_000
    tests = json.loads((rep / "expert_test.json").read_text())
    assert tests[0]["task"] == "packing" and tests[0]["n"] == 2
    assert main(["demos", "stats", str(tmp_path / "nope")]) == 2


def test_torch_dataloader_batches_samples(packing_ds: Path) -> None:
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    ds = DemoDataset(packing_ds, horizon=15)
    loader = torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True, num_workers=1,
                                         generator=torch.Generator().manual_seed(0))
    batch = next(iter(loader))
    assert batch["image"].shape == (4, 256, 256, 3) and batch["image"].dtype == torch.uint8
    assert batch["actions"].shape == (4, 15, 2) and batch["action_mask"].dtype == torch.bool
    assert batch["anchors"].shape == (4, 4, 2) and len(batch["instruction"]) == 4


def test_failed_search_is_recorded_not_retried(tmp_path: Path) -> None:
    """An expert that cannot succeed on any draw yields a 'failed' slot with no episodes that
    lists every draw tried, and a resume does not redo it (the search is deterministic)."""
    from swim_demos.experts.base import register_expert
    from swim_demos.experts.packing import PackingExpert, PackingRanges
    from swim_demos.generate import Job, filled_slots, finalize, plan_jobs, run_condition
    from swim_demos.writer import create_manifest

    weak = PackingRanges(peak=(0.01, 0.02), batch=3, max_rollouts=3)  # far too weak to curl
    register_expert("packing", lambda: PackingExpert(weak))
    try:
        cfg = GenerateConfig(out=str(tmp_path), tasks=("packing",), conditions=1, max_draws=3,
                             progress=False)
        manifest = create_manifest(tmp_path, cfg.identity())
        (job,) = plan_jobs(cfg)
        summary = run_condition(job)
    finally:
        from swim_demos.experts import base

        base._FACTORIES.clear()
    assert summary["status"] == "failed" and "not 4" in summary["error"] and summary["draws"] == 3
    meta = completed_conditions(tmp_path)["packing-train-0000"]  # under the slot's own id
    assert meta["spec"] == job.spec and meta["status"] == "failed" and meta["episodes"] == [] and meta["search"]["accepted"] == 0
    assert [d["condition_id"] for d in meta["draws"]] == [
        "packing-train-0000", "packing-train-0000.d1", "packing-train-0000.d2"]
    assert meta["search"]["rollouts"] == 9  # summed over the three draws
    assert isinstance(job, Job) and filled_slots(completed_conditions(tmp_path)) == {job.slot: meta["condition_id"]}
    run = finalize(tmp_path, [job], manifest, [summary], 0.0)
    assert run["per_task"]["packing"]["failed"] == 1
    # the same cap again: the failed slot is final; a larger cap retries it (now with the real expert)
    assert generate(cfg)["conditions_this_run"] == 0
    run = generate(GenerateConfig(out=str(tmp_path), tasks=("packing",), conditions=1, max_draws=4,
                                  workers=1, progress=False))
    assert run["conditions_this_run"] == 1 and run["per_task"]["packing"]["failed"] == 0
    assert filled_slots(completed_conditions(tmp_path)) == {job.slot: job.slot}  # solved at its own first draw


class _FailsFirstDraw:
    """The real packing expert, except that it gives up on every slot's own (first) draw."""

    def __init__(self) -> None:
        from swim_demos.experts.packing import PackingExpert

        self.inner = PackingExpert()
        self.task = self.inner.task
        self.last_search = None

    def plan(self, spec, rng, n=4):
        from swim_demos.experts.base import ExpertPlanError, SearchStats

        if ".d" not in spec.condition_id:
            self.last_search = SearchStats(rollouts=1)
            raise ExpertPlanError(f"{spec.condition_id}: refused by the test expert")
        out = self.inner.plan(spec, rng, n)
        self.last_search = self.inner.last_search
        return out


def test_unsolved_slot_is_filled_by_a_redraw_and_resume_keeps_it(tmp_path: Path) -> None:
    from spirob.scene import SceneSpec
    from swim_demos.experts.base import register_expert
    from swim_demos.generate import filled_slots, finalize, plan_jobs, run_condition
    from swim_demos.writer import create_manifest

    register_expert("packing", _FailsFirstDraw)
    try:
        cfg = GenerateConfig(out=str(tmp_path), tasks=("packing",), conditions=1, progress=False)
        manifest = create_manifest(tmp_path, cfg.identity())
        (job,) = plan_jobs(cfg)
        summary = run_condition(job)
    finally:
        from swim_demos.experts import base

        base._FACTORIES.clear()
    assert summary["status"] == "ok" and summary["draws"] == 2
    assert filled_slots(completed_conditions(tmp_path)) == {"packing-train-0000": "packing-train-0000.d1"}
    finalize(tmp_path, [job], manifest, [summary], 0.0)
    ds = DemoDataset(tmp_path)
    assert len(ds.episodes) == 4
    first = SceneSpec.from_dict(job.spec)
    for e in ds.episodes:
        spec = SceneSpec.from_dict(e["spec"])
        assert e["condition_id"] == spec.condition_id == "packing-train-0000.d1" and e["draw"] == 1
        assert e["slot"] == "packing-train-0000" and e["success"] is True
        assert spec.direction == first.direction and spec.robot != first.robot  # same slot, new draw
    # a resume sees the slot as filled: nothing is redone (no workers are even started)
    run = generate(cfg)
    assert run["conditions_this_run"] == 0 and run["per_task"]["packing"]["redrawn"] == 1


def test_second_generation_into_same_folder_is_refused(tmp_path: Path) -> None:
    from swim_flow.folder_lock import FolderBusyError, lock_folder

    held = lock_folder(tmp_path, "generation")
    try:
        with pytest.raises(FolderBusyError, match=r"another generation \(pid \d+\) is writing"):
            generate(GenerateConfig(out=str(tmp_path), tasks=("packing",), conditions=1, progress=False))
    finally:
        held.close()


def test_confuser_generation_plans_the_confuser_layouts_and_keeps_old_manifests_resumable(tmp_path: Path) -> None:
    """``--confusers P`` reaches the sampler for the slots and their redraws, is part of a
    dataset's identity only when set (so datasets made before the option resume), and is refused
    for the test split and outside [0, 1]."""
    from spirob.sampling import get_condition
    from spirob.scene import SceneSpec
    from swim_demos.generate import plan_jobs

    plain = GenerateConfig(out=str(tmp_path), tasks=("reaching",), conditions=6, progress=False)
    conf = GenerateConfig(out=str(tmp_path), tasks=("reaching",), conditions=6, confusers=1.0, progress=False)
    assert "confusers" not in plain.identity() and conf.identity()["confusers"] == 1.0
    jobs = plan_jobs(conf)
    assert [SceneSpec.from_dict(j.spec) for j in jobs] == [get_condition("reaching", "train", i, confusers=1.0)
                                                          for i in range(6)]
    assert jobs[0].draw(1) == get_condition("reaching", "train", 0, draw=1, confusers=1.0)
    assert [j.spec for j in jobs] != [j.spec for j in plan_jobs(plain)]
    with pytest.raises(ValueError, match="confusers: only training layouts"):
        GenerateConfig(out=str(tmp_path), split="test", confusers=0.5).validate()
    with pytest.raises(ValueError, match=r"confusers: must be a number in \[0, 1\]"):
        GenerateConfig(out=str(tmp_path), confusers=2.0).validate()
    proc = subprocess.run([sys.executable, "-m", "swim_flow.cli", "demos", "generate", "--out", str(tmp_path / "x"),
                           "--confusers", "-1"], capture_output=True, text=True)
    assert proc.returncode == 2 and "confusers: must be a number in [0, 1], got -1.0" in proc.stderr


def test_confusers_per_task_change_only_that_tasks_layouts(tmp_path: Path) -> None:
    """``--confusers reaching=1`` gives reaching layouts their same-colour distractor and leaves
    grasping's the paper's (so a grasping search is the very one of a plain dataset); one share for
    both tasks keeps the number identity of datasets made before per-task shares."""
    from spirob.sampling import get_condition
    from spirob.scene import SceneSpec
    from swim_demos.cli import _confuser_choice, _confuser_shares
    from swim_demos.generate import plan_jobs

    tasks = ("reaching", "grasping")
    plain = GenerateConfig(out=str(tmp_path), tasks=tasks, conditions=4, progress=False)
    per_task = GenerateConfig(out=str(tmp_path), tasks=tasks, conditions=4, confusers={"reaching": 1.0},
                              progress=False).validate()
    assert per_task.identity()["confusers"] == {"reaching": 1.0}
    jobs, plain_jobs = plan_jobs(per_task), plan_jobs(plain)
    reach = [SceneSpec.from_dict(j.spec) for j in jobs if j.task == "reaching"]
    assert reach == [get_condition("reaching", "train", i, confusers=1.0) for i in range(4)]
    assert reach != [SceneSpec.from_dict(j.spec) for j in plain_jobs if j.task == "reaching"]
    assert [j.spec for j in jobs if j.task == "grasping"] == [j.spec for j in plain_jobs if j.task == "grasping"]
    assert {j.confusers for j in jobs if j.task == "grasping"} == {0.0}
    both = GenerateConfig(out=str(tmp_path), confusers={"reaching": 0.5, "grasping": 0.5})
    assert both.identity()["confusers"] == 0.5 == GenerateConfig(out=str(tmp_path), confusers=0.5).identity()["confusers"]

    assert _confuser_shares([_confuser_choice("0.5"), _confuser_choice("grasping=0")]) == {"reaching": 0.5,
                                                                                            "grasping": 0.0}
    assert _confuser_shares([_confuser_choice("0.25")]) == 0.25 and _confuser_shares([]) == 0.0
    with pytest.raises(ValueError, match="confusers: only reaching and grasping layouts have distractors, got task 'packing'"):
        GenerateConfig(out=str(tmp_path), confusers={"packing": 1.0}).validate()
    with pytest.raises(ValueError, match=r"confusers.reaching: must be a number in \[0, 1\], got 3"):
        GenerateConfig(out=str(tmp_path), confusers={"reaching": 3}).validate()
    proc = subprocess.run([sys.executable, "-m", "swim_flow.cli", "demos", "generate", "--out", str(tmp_path / "x"),
                           "--confusers", "reaching=lots"], capture_output=True, text=True)
    assert proc.returncode == 2 and "expected P or TASK=P with P a number" in proc.stderr
