"""The checkpoint that ships with the repository loads and still does its job on held-out scenes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "checkpoints" / "swim_vla"


def test_the_shipped_checkpoint_is_a_diagnostics_swim_vla_in_fp16():
    from swim_vla.policy import Policy

    policy = Policy.load(SHIPPED)
    meta = policy.meta
    assert meta["method"] == "SWIM-VLA" and meta["kind"] == "diagnostics" and policy.has_anchors
    assert meta["dataset_fingerprint"] == "849dad5ecd3185c0+mirror"  # 792 trajectories, canonical grasps, mirrored
    assert meta["extra"]["export"]["storage_dtype"] == "float16"
    assert (SHIPPED / "model.safetensors").stat().st_size < 15 * 2**20
    out = policy.predict(np.full((256, 256, 3), 140, np.uint8), "grasp the green cylinder", [0.4025, 0.4025])
    assert out.commands.shape == (15, 2) and np.isfinite(out.commands).all()
    assert out.commands.min() >= -1e-6 and out.commands.max() <= 0.15 + 1e-6  # q01..q99 of pull-only torques
    where = policy.locate(np.full((256, 256, 3), 140, np.uint8), "grasp the green cylinder", [0.4025, 0.4025])
    assert where.shape == (2,) and np.isfinite(where).all() and (0 <= where).all() and (where <= 1).all()  # its locator


def test_the_shipped_checkpoint_grasps_held_out_objects(tmp_path):
    """A short held-out check: the first 6 grasping test conditions (4 of them, 0, 2, 3 and 4,
    succeed in the full evaluation; a broken checkpoint grasps none). One success is required, not a rate."""
    out = tmp_path / "eval"
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "eval", "--policy", str(SHIPPED), "--out", str(out),
                        "--task", "grasping", "--conditions", "6", "--no-progress"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 6
    assert sum(row["success"] for row in rows) >= 1, [row["reason"] for row in rows]


def test_the_shipped_checkpoint_is_the_tables_swim_vla():
    """`swim-flow benchmark sim --take swim_vla=checkpoints/swim_vla` (docs/policy.md) holds only if the
    shipped checkpoint is configs/policy/swim_vla.yaml trained for the table's 20,000 steps; the
    four method configs differ from it only in what the paper's table varies."""
    from swim_deploy.benchmark_sim import _check_taken, _flat
    from swim_vla.checkpoint import read_checkpoint
    from swim_vla.configuration_swim_vla import SwimVLAConfig

    conf, _, _ = read_checkpoint(SHIPPED, ("deployable", "diagnostics"))
    _check_taken("swim_vla", SHIPPED, conf, ROOT / "configs" / "policy" / "swim_vla.yaml", 20000)
    base = _flat(SwimVLAConfig.from_yaml(ROOT / "configs" / "policy" / "swim_vla.yaml").to_dict())
    varied = {"swim_vla_no_vsp": {"vsp.weight"}, "swim_vla_no_diffusion": {"head.kind"},
              "openvla_oft": {"vsp.weight", "head.kind"}}
    for key, keys in varied.items():
        other = _flat(SwimVLAConfig.from_yaml(ROOT / "configs" / "policy" / f"{key}.yaml").to_dict())
        assert {k for k in set(base) | set(other) if k != "name" and base.get(k) != other.get(k)} == keys, key
