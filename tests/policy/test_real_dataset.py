"""swim_vla trains from the real swim_demos.dataset.DemoDataset (a packing-only dataset built here)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from policy_helpers import tiny_config


@pytest.fixture(scope="module")
def packing_dataset(tmp_path_factory):
    pytest.importorskip("mujoco")
    from swim_demos.generate import GenerateConfig, generate

    out = tmp_path_factory.mktemp("demos") / "packing"
    generate(GenerateConfig(out=str(out), tasks=("packing",), conditions=1, workers=1, n_per_condition=2,
                            progress=False))
    return out


def test_train_load_predict_on_real_demo_dataset(packing_dataset, tmp_path):
    from swim_demos.dataset import DemoDataset
    from swim_vla.policy import Policy
    from swim_vla.train import train

    ds = DemoDataset(packing_dataset)
    assert len(ds) > 8 and ds.horizon == 15
    cfg = tiny_config("swim_vla", **{"train.log_every": 1, "train.batch_size": 4})
    res = train(cfg, tmp_path / "run", data_dir=packing_dataset, steps=4, progress=False)
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert all(np.isfinite(float(r["loss"])) and float(r["vsp_px"]) > 0 for r in rows)

    pol = Policy.load(res["policy_diagnostics"])
    assert pol.meta["dataset_fingerprint"] == ds.fingerprint  # the checkpoint names the data it saw
    items = [ds[0], ds[len(ds) - 1]]
    out = pol.predict(np.stack([it["image"] for it in items]), [it["instruction"] for it in items],
                      np.stack([it["tendons"] for it in items]))
    assert out.commands.shape == (2, 15, 2) and out.anchors.shape == (2, 4, 2)
    assert np.isfinite(out.commands).all()
    # outputs are in physical units: inside the dataset's own q01/q99 command bounds
    lo = np.array(ds.stats["commands"]["q01"]) - 1e-6
    hi = np.array(ds.stats["commands"]["q99"]) + 1e-6
    assert (out.commands >= lo).all() and (out.commands <= hi).all()
    single = pol.predict(items[0]["image"], items[0]["instruction"], items[0]["tendons"])
    again = pol.predict(items[0]["image"], items[0]["instruction"], items[0]["tendons"])
    assert single.commands.shape == (15, 2)
    np.testing.assert_array_equal(single.commands, again.commands)  # seeded DDIM: reproducible query


def test_episode_starts_are_drawn_start_weight_times_as_often(packing_dataset, tmp_path):
    import torch

    from swim_demos.dataset import DemoDataset
    from swim_vla.train import sample_weights, train

    ds = DemoDataset(packing_dataset)
    steps = ds.sample_steps()
    assert steps.tolist() == [ds.locate(i)[1] for i in range(len(ds))]  # each sample's step in its episode
    assert ds.sample_tasks().tolist() == [ds.episodes[ds.locate(i)[0]]["task"] for i in range(len(ds))]
    cfg = tiny_config("swim_vla", **{"train.start_weight": 4.0, "train.start_steps": 2})
    w = sample_weights(ds, cfg)
    assert w.tolist() == [4.0 if t < 2 else 1.0 for t in steps]
    draws = torch.multinomial(w, 20000, replacement=True, generator=torch.Generator().manual_seed(0))
    early = float((torch.from_numpy(steps)[draws] < 2).float().mean())
    n_early = int((steps < 2).sum())
    want = 4 * n_early / (4 * n_early + len(ds) - n_early)
    assert abs(early - want) < 0.02 and early > 2 * n_early / len(ds)
    res = train(cfg, tmp_path / "run", data_dir=packing_dataset, steps=2, progress=False)  # the sampler runs
    assert (tmp_path / "run" / "policy").is_dir() and res


def test_start_weight_needs_per_sample_steps_and_a_positive_value():
    from swim_vla.configuration_swim_vla import ConfigError
    from swim_vla.synthetic import SyntheticDemoDataset
    from swim_vla.train import sample_weights

    with pytest.raises(ConfigError, match="train.start_weight and train.task_shares need a dataset"):
        sample_weights(SyntheticDemoDataset(4), tiny_config("swim_vla", **{"train.start_weight": 3.0}))
    with pytest.raises(ConfigError, match="train.start_weight must be > 0"):
        tiny_config("swim_vla", **{"train.start_weight": 0.0})
    with pytest.raises(ConfigError, match=r"train.start_tasks\[1\] must be one of \['packing', 'reaching', "
                                          r"'grasping'\], got 'grasp'"):
        tiny_config("swim_vla", **{"train.start_tasks": ["reaching", "grasp"]})
    with pytest.raises(ConfigError, match="train.start_tasks must be a list, got 'reaching'"):
        tiny_config("swim_vla", **{"train.start_tasks": "reaching"})


def test_tendon_velocity_reads_the_change_over_the_last_step(packing_dataset, tmp_path):
    import json

    from swim_demos.dataset import DemoDataset
    from swim_demos.mirror import MirroredDemos
    from swim_vla.checkpoint import CheckpointError
    from swim_vla.normalization import delta_normalizer
    from swim_vla.policy import Policy
    from swim_vla.train import train

    ds = DemoDataset(packing_dataset)
    series = ds.tendon_series()
    ep0 = series[0]
    assert np.array_equal(ds[0]["prev_tendons"], ep0[0]) and np.array_equal(ds[5]["prev_tendons"], ep0[4])
    assert np.array_equal(ds[5]["tendons"], ep0[5])
    # symmetric bounds from |change| (so a mirrored dataset needs no other), over both columns
    norm = delta_normalizer(series)
    b = np.quantile(np.abs(np.concatenate([np.diff(t, axis=0) for t in series])).reshape(-1), 0.99)
    np.testing.assert_allclose(norm.q99, [b, b], rtol=1e-6)
    np.testing.assert_allclose(norm.q01, [-b, -b], rtol=1e-6)
    assert b > 0
    assert len(MirroredDemos(ds).tendon_series()) >= len(series)

    res = train(tiny_config("swim_vla", tendon_velocity=True, **{"train.batch_size": 4}), tmp_path / "run",
                data_dir=packing_dataset, steps=3, progress=False)
    policy = Policy.load(res["policy"])
    assert policy.reads_tendon_change and "tendon_deltas" in policy.normalizers
    it = ds[5]
    still = policy.predict(it["image"], it["instruction"], it["tendons"], seed=1).commands
    np.testing.assert_array_equal(
        still, policy.predict(it["image"], it["instruction"], it["tendons"], seed=1,
                              previous_tendon_lengths=it["tendons"]).commands)  # None = at rest
    moving = policy.predict(it["image"], it["instruction"], it["tendons"], seed=1,
                            previous_tendon_lengths=it["tendons"] - 5 * b).commands
    assert not np.allclose(still, moving)  # the change is read
    with pytest.raises(Exception, match="previous_tendon_lengths shape"):
        policy.predict(it["image"], it["instruction"], it["tendons"], previous_tendon_lengths=[0.4])
    # the virtual rollout feeds it (the simulator's float64 lengths, one step back) end to end
    from spirob.sampling import sample_conditions
    from swim_deploy.virtual_rollout import virtual_rollout

    res = virtual_rollout(policy, sample_conditions("packing", "test", n=1)[0], max_steps=16, stop_on_success=False)
    assert res.commands.shape == (16, 2) and np.isfinite(res.commands).all()
    # a tendon_velocity checkpoint whose stats lost the change normaliser is refused at load
    meta_path = tmp_path / "run" / "policy" / "meta.json"
    meta = json.loads(meta_path.read_text())
    del meta["stats"]["tendon_deltas"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="tendon_deltas"):
        Policy.load(tmp_path / "run" / "policy")


def test_a_checkpoint_without_tendon_velocity_ignores_the_previous_lengths(packing_dataset, tmp_path):
    from swim_demos.dataset import DemoDataset
    from swim_vla.policy import Policy
    from swim_vla.train import train

    res = train(tiny_config("swim_vla", **{"train.batch_size": 4}), tmp_path / "run", data_dir=packing_dataset,
                steps=2, progress=False)
    policy = Policy.load(res["policy"])
    it = DemoDataset(packing_dataset)[5]
    assert not policy.reads_tendon_change
    np.testing.assert_array_equal(
        policy.predict(it["image"], it["instruction"], it["tendons"], seed=1).commands,
        policy.predict(it["image"], it["instruction"], it["tendons"], seed=1,
                       previous_tendon_lengths=it["tendons"] - 0.01).commands)


def test_episode_clock_reads_the_commands_executed_so_far(packing_dataset, tmp_path):
    import torch

    from swim_demos.dataset import DemoDataset
    from swim_demos.mirror import mirror_sample
    from swim_vla.normalization import CLOCK_SPAN_STEPS, clock_feature
    from swim_vla.policy import Policy, PolicyInputError
    from swim_vla.train import train

    ds = DemoDataset(packing_dataset)
    for i in (0, 5, len(ds) - 1):
        assert ds[i]["step"] == ds.locate(i)[1]
    assert mirror_sample(ds[5])["step"] == 5  # a mirrored sample keeps the time (this dataset's mirrors
    # all land in test cells and are dropped, so MirroredDemos itself would hold none to check)
    np.testing.assert_allclose(clock_feature([0, CLOCK_SPAN_STEPS / 2, CLOCK_SPAN_STEPS, 3 * CLOCK_SPAN_STEPS]),
                               torch.tensor([[-1.0], [0.0], [1.0], [1.0]]))
    with pytest.raises(ValueError, match="step counts"):
        clock_feature([3, -1])

    res = train(tiny_config("swim_vla", episode_clock=True, **{"train.batch_size": 4}), tmp_path / "run",
                data_dir=packing_dataset, steps=3, progress=False)
    policy = Policy.load(res["policy"])
    assert policy.reads_episode_clock and policy.cfg.proprio_input_dim == 3
    it = ds[5]
    early = policy.predict(it["image"], it["instruction"], it["tendons"], seed=1, step=0).commands
    late = policy.predict(it["image"], it["instruction"], it["tendons"], seed=1, step=60).commands
    assert not np.allclose(early, late)  # the clock is read
    with pytest.raises(PolicyInputError, match="reads the episode clock"):
        policy.predict(it["image"], it["instruction"], it["tendons"])
    with pytest.raises(PolicyInputError, match="count >= 0"):
        policy.predict(it["image"], it["instruction"], it["tendons"], step=-2)
    # a checkpoint without the clock ignores it
    plain = Policy.load(train(tiny_config("swim_vla", **{"train.batch_size": 4}), tmp_path / "plain",
                              data_dir=packing_dataset, steps=2, progress=False)["policy"])
    assert not plain.reads_episode_clock
    np.testing.assert_array_equal(plain.predict(it["image"], it["instruction"], it["tendons"], seed=1, step=0).commands,
                                  plain.predict(it["image"], it["instruction"], it["tendons"], seed=1, step=60).commands)


def test_previous_command_reads_the_command_sent_before_the_frame(packing_dataset, tmp_path):
    from swim_demos.dataset import DemoDataset
    from swim_demos.mirror import mirror_sample
    from swim_vla.policy import Policy, PolicyInputError
    from swim_vla.train import train

    ds = DemoDataset(packing_dataset)
    for i in (0, 5, len(ds) - 1):
        ep, t = ds.locate(i)
        want = ds.episode_arrays(ep)["commands"][t - 1] if t else np.zeros(2)
        np.testing.assert_array_equal(ds[i]["prev_command"], want)
    np.testing.assert_array_equal(ds[0]["prev_command"], [0.0, 0.0])  # nothing sent before an episode
    assert ds[5]["prev_command"][0] != ds[5]["prev_command"][1]  # so that a swap shows
    np.testing.assert_array_equal(mirror_sample(ds[5])["prev_command"], ds[5]["prev_command"][::-1])  # drives swap

    res = train(tiny_config("swim_vla", previous_command=True, **{"train.batch_size": 4, "locator.enabled": True}),
                tmp_path / "run",
                data_dir=packing_dataset, steps=3, progress=False)
    policy = Policy.load(res["policy"])
    assert policy.reads_previous_command and policy.cfg.proprio_input_dim == 4
    it = ds[5]
    rest = policy.predict(it["image"], it["instruction"], it["tendons"], seed=1, previous_command=[0.0, 0.0]).commands
    pulling = policy.predict(it["image"], it["instruction"], it["tendons"], seed=1,
                             previous_command=[0.12, 0.0]).commands
    assert not np.allclose(rest, pulling)  # the last command is read
    with pytest.raises(PolicyInputError, match="reads the last command sent"):
        policy.predict(it["image"], it["instruction"], it["tendons"])
    with pytest.raises(PolicyInputError, match=r"previous_command shape must be \(2,\)"):
        policy.predict(it["image"], it["instruction"], it["tendons"], previous_command=[0.1])
    with pytest.raises(PolicyInputError, match="NaN"):
        policy.predict(it["image"], it["instruction"], it["tendons"], previous_command=[0.1, float("nan")])
    assert policy.locate(it["image"], it["instruction"], it["tendons"]) is not None  # locate needs none


class _Samples:
    """Per-sample steps and tasks, all that the sampling weights read."""

    def __init__(self, tasks: list[str], steps: list[int]) -> None:
        self.tasks, self.steps = np.asarray(tasks), np.asarray(steps)

    def sample_tasks(self):
        return self.tasks

    def sample_steps(self):
        return self.steps


def test_task_shares_set_each_tasks_share_of_the_draws_and_keep_start_weights_within_it():
    """A corrected dataset has far more grasping samples: ``train.task_shares`` gives every task its
    share of the draws back, and start_weight still weighs a task's starts against its other samples."""
    from swim_vla.train import sample_weights

    ds = _Samples(["reaching"] * 10 + ["grasping"] * 90, list(range(10)) + list(range(90)))
    cfg = tiny_config("swim_vla", **{"train.start_weight": 5.0, "train.start_steps": 2,
                                     "train.start_tasks": ["reaching"],
                                     "train.task_shares": {"reaching": 1.0, "grasping": 3.0}})
    w = sample_weights(ds, cfg).numpy()
    reach, grasp = ds.tasks == "reaching", ds.tasks == "grasping"
    assert w.sum() == pytest.approx(1.0)
    assert w[reach].sum() == pytest.approx(0.25) and w[grasp].sum() == pytest.approx(0.75)
    assert w[0] == pytest.approx(5 * w[5]) and w[1] == pytest.approx(w[0])  # reaching's starts, 5x
    assert np.allclose(w[grasp], w[grasp][0])  # grasping's starts are not weighted
    plain = sample_weights(ds, tiny_config("swim_vla", **{"train.start_weight": 5.0, "train.start_steps": 2,
                                                           "train.start_tasks": ["reaching"]})).numpy()
    assert plain[reach].sum() / plain.sum() == pytest.approx(18 / 108)  # without shares: as the data has it
    assert sample_weights(ds, tiny_config("swim_vla")) is None  # uniform draws


def test_task_shares_errors_name_the_task_and_the_key():
    from swim_vla.configuration_swim_vla import ConfigError
    from swim_vla.train import sample_weights

    ds = _Samples(["reaching", "grasping"], [0, 0])
    with pytest.raises(ConfigError, match=r"train.task_shares has no share for 'grasping', a task of the data"):
        sample_weights(ds, tiny_config("swim_vla", **{"train.task_shares": {"reaching": 1.0}}))
    with pytest.raises(ConfigError, match=r"train.task_shares.packing: the data has no packing samples"):
        sample_weights(ds, tiny_config("swim_vla", **{"train.task_shares": {"reaching": 1, "grasping": 1,
                                                                             "packing": 1}}))
    with pytest.raises(ConfigError, match=r"train.task_shares.grasp: not a task \(known: \['packing'"):
        tiny_config("swim_vla", **{"train.task_shares": {"grasp": 1.0}})
    with pytest.raises(ConfigError, match=r"train.task_shares.reaching must be > 0"):
        tiny_config("swim_vla", **{"train.task_shares": {"reaching": 0}})
    with pytest.raises(ConfigError, match=r"train.task_shares.reaching must be a number, got 'half'"):
        tiny_config("swim_vla", **{"train.task_shares": {"reaching": "half"}})
    with pytest.raises(ConfigError, match=r"train.task_shares must be a mapping, got \['reaching'\]"):
        tiny_config("swim_vla", **{"train.task_shares": ["reaching"]})
