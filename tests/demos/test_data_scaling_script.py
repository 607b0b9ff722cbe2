"""scripts/data_scaling.sh refuses bad arguments before it generates, trains or copies anything."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "data_scaling.sh"


def _made() -> set[Path]:
    return set((ROOT / "data").glob("demos_scale*")) | set((ROOT / "runs" / "levers").glob("scale*"))


@pytest.mark.parametrize("args, message", [
    ([], "usage: scripts/data_scaling.sh FACTOR"),
    (["0"], "FACTOR: a positive integer, got '0'"),
    (["2x"], "FACTOR: a positive integer, got '2x'"),
    (["97", "no/such/dataset"], "BASE_DATASET: no manifest.json in 'no/such/dataset'"),
])
def test_bad_arguments_are_refused_by_name(args: list[str], message: str) -> None:
    before = _made()
    r = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and message in r.stderr
    assert _made() == before  # no dataset copied, no run folder made
