"""Every policy config in the repository loads and validates: a lever config that documented a run
must still reproduce it (docs/policy.md names each by file), and its `name` is its file's."""

from __future__ import annotations

from pathlib import Path

import pytest

from swim_vla.configuration_swim_vla import SwimVLAConfig

ROOT = Path(__file__).resolve().parents[2] / "configs" / "policy"
CONFIGS = sorted(ROOT.rglob("*.yaml"))


def test_the_repository_has_the_four_methods_and_the_levers():
    names = {p.stem for p in CONFIGS}
    assert {"swim_vla", "swim_vla_no_vsp", "swim_vla_no_diffusion", "openvla_oft"} <= names, names
    assert "swim_vla_bounds" in names


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_loads_and_names_itself(path):
    cfg = SwimVLAConfig.from_yaml(path)
    assert cfg.name == path.stem


def test_the_bounds_lever_differs_from_the_shipped_recipe_in_its_normalisation_only():
    base = SwimVLAConfig.from_yaml(ROOT / "swim_vla.yaml").to_dict()
    lever = SwimVLAConfig.from_yaml(ROOT / "levers" / "swim_vla_bounds.yaml").to_dict()
    diff = {k for k in base if base[k] != lever[k]}
    assert diff == {"name", "normalization"}, diff
    assert lever["normalization"] == {"commands": "bounds", "tendons": "bounds_q99"}
