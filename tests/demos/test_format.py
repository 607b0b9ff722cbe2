"""Format, writer and loader on small synthetic episodes (no simulator needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swim_demos import format as fmt
from swim_demos.dataset import DemoDataset
from swim_demos.experts.base import (
    ExpertPlanError, check_plan, min_pairwise_distance, select_distinct, sequence_distance,
)
from swim_demos.generate import finalize
from swim_demos.writer import ConditionWriter, create_manifest, rebuild_index, remove_partial

LENGTHS = {"c-a": 7, "c-b": 20}


def _frame(cond: int, t: int) -> np.ndarray:
    img = np.zeros(fmt.IMAGE_SHAPE, np.uint8)
    img[..., 0] = t  # the step is readable from the pixels: checks frame/step alignment
    img[..., 1] = cond
    return img


def _write(root: Path, cid: str, ci: int, length: int, n: int = 2) -> None:
    w = ConditionWriter(root, cid)
    for k in range(n):
        w.begin_episode()
        for t in range(length):
            cmd = np.array([0.001 * t + k, 0.1 * ci], np.float32)
            anchors = np.full((4, 2), t / 100.0, np.float32)
            w.add_step(_frame(ci, t), np.array([t, -t], np.float32), cmd, anchors,
                       np.zeros((26, 2), np.float32) + t)
        w.end_episode(_frame(ci, 255), np.zeros((26, 2)), {"task": "packing", "instruction": f"curl {cid}"})
    w.commit({"task": "packing", "order": ci, "status": "ok", "search": {}, "min_pairwise_distance": 1.0})


@pytest.fixture()
def synth(tmp_path: Path) -> Path:
    create_manifest(tmp_path, {"seed": 0})
    for ci, (cid, n) in enumerate(LENGTHS.items()):
        _write(tmp_path, cid, ci, n)
    manifest = fmt.read_json(tmp_path / fmt.MANIFEST)
    finalize(tmp_path, [], manifest, [], 0.0)
    return tmp_path


def test_loader_alignment_chunks_and_padding(synth: Path) -> None:
    ds = DemoDataset(synth, horizon=15)
    assert len(ds) == 2 * sum(LENGTHS.values())
    assert len(ds.episodes) == 4
    ep_start = 0
    for e in ds.episodes:
        n = e["length"]
        for t in (0, n // 2, n - 1):
            s = ds[ep_start + t]
            assert s["image"].dtype == np.uint8 and s["image"].shape == (256, 256, 3)
            assert int(s["image"][0, 0, 0]) == t  # the frame of step t
            np.testing.assert_allclose(s["anchors"], t / 100.0, atol=1e-6)
            np.testing.assert_allclose(s["tendons"], [t, -t])
            k = e["index_in_condition"]
            valid = min(15, n - t)
            assert s["action_mask"].tolist() == [True] * valid + [False] * (15 - valid)
            np.testing.assert_allclose(s["actions"][:valid, 0], 0.001 * np.arange(t, t + valid) + k, atol=1e-6)
            # padding repeats the last command of the episode
            np.testing.assert_allclose(s["actions"][valid:, 0], 0.001 * (n - 1) + k, atol=1e-6)
            assert s["actions"].dtype == np.float32 and s["tendons"].dtype == np.float32
            assert s["instruction"] == e["instruction"] and s["task"] == "packing"
        ep_start += n
    assert set(ds.stats) == {"commands", "tendons"}
    assert len(ds.stats["commands"]["q01"]) == 2
    assert ds.stats["commands"]["min"][1] == pytest.approx(0.0)
    assert ds.stats["commands"]["max"][1] == pytest.approx(0.1, rel=1e-5)
    assert DemoDataset(synth, horizon=3)[0]["actions"].shape == (3, 2)
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_index_rebuild_is_idempotent_and_fingerprint_tracks_content(synth: Path) -> None:
    fp = DemoDataset(synth).fingerprint
    rebuild_index(synth)
    assert DemoDataset(synth).fingerprint == fp
    # a leftover temp dir of a killed worker is not part of the dataset and is cleaned up
    (synth / fmt.CONDITIONS / ".tmp-c-c-123" / "ep0").mkdir(parents=True)
    assert len(remove_partial(synth)) == 1
    _write(synth, "c-c", 2, 5)
    rebuild_index(synth)
    assert DemoDataset(synth).fingerprint != fp


def _expect_error(root: Path, path: Path, match: str) -> None:
    with pytest.raises(fmt.DatasetFormatError, match=match) as info:
        DemoDataset(root)
    assert info.value.path == path


def test_truncated_array_names_the_file(synth: Path) -> None:
    p = synth / "conditions/c-b/ep1/commands.npy"
    p.write_bytes(p.read_bytes()[:-17])
    _expect_error(synth, p, "corrupt or truncated")


def test_corrupt_frame_names_the_file(synth: Path) -> None:
    p = synth / "conditions/c-a/ep0/frames" / fmt.frame_name(3)
    p.write_bytes(b"\x89PNG garbage")
    ds = DemoDataset(synth)
    with pytest.raises(fmt.DatasetFormatError, match="corrupt") as info:
        ds[3]
    assert info.value.path == p


def test_missing_stats_names_the_file(synth: Path) -> None:
    (synth / fmt.STATS).unlink()
    _expect_error(synth, synth / fmt.STATS, "missing")


def test_incompatible_version_names_the_manifest(synth: Path) -> None:
    m = json.loads((synth / fmt.MANIFEST).read_text())
    m["format_version"] = 99
    (synth / fmt.MANIFEST).write_text(json.dumps(m))
    _expect_error(synth, synth / fmt.MANIFEST, "incompatible")


def test_truncated_index_names_the_line(synth: Path) -> None:
    p = synth / fmt.EPISODES
    p.write_text(p.read_text()[:-40])
    _expect_error(synth, p, "line 4")


def test_wrong_shape_names_the_file(synth: Path) -> None:
    p = synth / "conditions/c-a/ep0/anchors.npy"
    np.save(p, np.zeros((7, 3, 2), np.float32))
    _expect_error(synth, p, r"shape \(7, 3, 2\)")


def test_distinctness_measure() -> None:
    a = np.zeros((10, 2))
    b = np.concatenate([np.zeros((10, 2)), np.zeros((5, 2))])  # same, held longer
    c = np.full((10, 2), 0.03)
    assert sequence_distance(a, b) == 0.0
    assert sequence_distance(a, c) == pytest.approx(0.03 * np.sqrt(2))
    assert min_pairwise_distance([a, c, c + 0.001]) == pytest.approx(0.001 * np.sqrt(2))
    cands = [np.full((5, 2), v) for v in (0.0, 0.001, 0.05, 0.1, 0.1005)]
    chosen = select_distinct(cands, 3, threshold=0.04)
    assert chosen is not None and len(set(chosen)) == 3
    assert min_pairwise_distance([cands[i] for i in chosen]) >= 0.04
    assert select_distinct(cands, 4, threshold=0.04) is None
    with pytest.raises(ExpertPlanError, match="not distinct"):
        check_plan([a, a + 0.001], 2, 0.0, 0.16)
    with pytest.raises(ExpertPlanError, match="torque range"):
        check_plan([a, c + 1.0], 2, 0.0, 0.16)
