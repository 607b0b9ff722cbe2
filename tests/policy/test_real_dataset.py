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
