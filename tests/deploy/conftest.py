"""Shared deployment-test fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def packing_demos(tmp_path_factory):
    """A real (tiny) demonstration dataset: one packing condition, two expert episodes."""
    from swim_demos.generate import GenerateConfig, generate

    out = tmp_path_factory.mktemp("demos") / "packing"
    generate(GenerateConfig(out=str(out), tasks=("packing",), conditions=1, workers=1, n_per_condition=2,
                            progress=False))
    return out
