"""The shipped dataflows: valid, and the hardware variants differ from the twin ones by configuration only."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
FLOWS = sorted((ROOT / "dataflows").rglob("*.yaml"))
#: what may differ between a twin dataflow and its hardware variant: where the robot is
HARDWARE_KEYS = {
    "camera": {"source"},
    "can_motor": {"interface", "channel", "endpoint", "bitrate", "node_ids", "spool_radius", "home_lengths"},
    "segmenter": {"calibration"},
    "policy": {"calibration"},
}


@pytest.mark.parametrize("flow", FLOWS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_shipped_dataflow_validates(flow: Path):
    r = subprocess.run([sys.executable, "-m", "swim_flow.cli", "validate", str(flow)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("name", ["swim", "direct"])
def test_the_hardware_variant_is_the_same_deployment_configured_for_a_rig(name: str):
    twin = yaml.safe_load((ROOT / "dataflows" / f"{name}.yaml").read_text())
    hw = yaml.safe_load((ROOT / "dataflows" / "hardware" / f"{name}.yaml").read_text())
    twin_nodes = {n["id"]: n for n in twin["nodes"] if n["node"] != "twin"}
    hw_nodes = {n["id"]: n for n in hw["nodes"]}
    assert twin_nodes.keys() == hw_nodes.keys()
    for nid, t in twin_nodes.items():
        h = hw_nodes[nid]
        assert t["node"] == h["node"] and t.get("inputs") == h.get("inputs"), nid
        assert t.get("finishes_run") == h.get("finishes_run"), nid
        tp, hp = t.get("params") or {}, h.get("params") or {}
        allowed = HARDWARE_KEYS.get(t["node"], set())
        differ = {k for k in tp.keys() | hp.keys() if tp.get(k, hp.get(k)) != hp.get(k, tp.get(k))}
        assert differ <= allowed, f"{name}: {nid} differs in {sorted(differ - allowed)}"
    assert any(n["params"].get("interface") == "socketcan" for n in hw["nodes"] if n["node"] == "can_motor")
    assert twin.get("recording") == hw.get("recording")
