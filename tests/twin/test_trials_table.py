"""The trials table: Wilson intervals, and several runs of one cell adding up (not overwriting)."""

import pytest

from swim_twin.trials import TrialResult, TrialsError, summary_table, wilson


def _res(task: str, idx: range, ok: set[int]) -> list[TrialResult]:
    return [TrialResult(index=i, condition_id=f"{task}-test-{i:04d}", instruction="x", success=i in ok, reason="",
                        metrics={}, exit_code=0, wall_s=1.0, planning_s=None, execution_s=None, policy_ms=[],
                        marker_xy=[0.3, 0.0], recording="") for i in idx]


def test_wilson_matches_known_values() -> None:
    lo, hi = wilson(15, 20)
    assert lo == pytest.approx(0.531, abs=1e-3) and hi == pytest.approx(0.888, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0


def test_two_runs_of_one_cell_add_up() -> None:
    first = _res("grasping", range(0, 10), {1, 2})
    second = _res("grasping", range(10, 20), {12, 13, 14})
    table = summary_table([("swim", "grasping", 0.0, first), ("swim", "grasping", 0.0, second),
                           ("swim", "grasping", 700.0, first)])
    rows = {ln.split("|")[2].strip(): ln for ln in table.splitlines() if ln.startswith("| swim (twin)")}
    assert "5/20" in rows["0 ms"] and "2/10" in rows["700 ms"]


def test_a_condition_counted_twice_is_refused() -> None:
    run = _res("reaching", range(0, 5), {0})
    with pytest.raises(TrialsError, match="reaching-test-0000"):
        summary_table([("direct", "reaching", 0.0, run), ("direct", "reaching", 0.0, run)])
