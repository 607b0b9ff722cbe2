"""Grounding scenes (`swim-flow demos scenes`, `train.grounding_scenes`): fresh training layouts
whose labels sit on the named object, never a test cell, refused when damaged, and training the
locator when a config names them."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
from policy_helpers import tiny_config  # noqa: E402

from spirob.scene import Colour, SceneSpec  # noqa: E402
from spirob.sampling import condition_key, get_condition, split_of_cell  # noqa: E402
from swim_demos.format import DatasetFormatError  # noqa: E402
from swim_demos.grounding_scenes import GroundingScenes, SceneGenConfig, generate_scenes  # noqa: E402

pytest.importorskip("mujoco")

#: RGB the renderer gives each colour's top face, roughly (what the label must sit on)
HUE = {Colour.RED: 0, Colour.GREEN: 1, Colour.BLUE: 2}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scenes") / "s"
    generate_scenes(SceneGenConfig(out=str(out), n=12, confusers=0.5), progress=False)
    return out


def test_scenes_are_fresh_training_layouts_labelled_on_the_named_object(scenes):
    ds = GroundingScenes(scenes)
    assert len(ds) == 12 and ds.manifest["per_task"] == {"reaching": 6, "grasping": 6}
    demo_layouts = {json.dumps(get_condition(t, "train", i).to_dict()["objects"], sort_keys=True)
                    for t in ("reaching", "grasping") for i in range(6)}
    for i, row in enumerate(ds.rows):
        spec = SceneSpec.from_dict(row["spec"])
        assert row["task"] == ("reaching", "grasping")[i % 2] and row["instruction"] == spec.instruction
        assert split_of_cell(spec.task, condition_key(spec)) == "train"  # never a test cell
        assert json.dumps(row["spec"]["objects"], sort_keys=True) not in demo_layouts  # not a demonstration's
        item = ds[i]
        u, v = (item["target_uv"] * 256).astype(int)
        patch = item["image"][v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(int).mean(0)
        assert int(np.argmax(patch)) == HUE[spec.target.colour], (row["instruction"], patch)  # on the target


def test_a_finished_directory_is_kept_and_a_damaged_one_refused(scenes, tmp_path):
    stamp = (scenes / "scenes.jsonl").stat().st_mtime_ns
    again = generate_scenes(SceneGenConfig(out=str(scenes), n=12, confusers=0.5), progress=False)
    assert (scenes / "scenes.jsonl").stat().st_mtime_ns == stamp and again["count"] == 12
    with pytest.raises(DatasetFormatError, match="another configuration"):
        generate_scenes(SceneGenConfig(out=str(scenes), n=13, confusers=0.5), progress=False)
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("manifest.json", "frames"):
        src = scenes / name
        (broken / name).symlink_to(src, target_is_directory=src.is_dir())
    lines = (scenes / "scenes.jsonl").read_text().splitlines()
    (broken / "scenes.jsonl").write_text("\n".join(lines[:-1]) + "\n")  # truncated
    with pytest.raises(DatasetFormatError, match="scenes.jsonl.*differs from the manifest"):
        GroundingScenes(broken)
    with pytest.raises(DatasetFormatError, match="does not exist"):
        GroundingScenes(tmp_path / "nope")
    for bad, msg in ((dict(n=0), "n: must be a positive integer"), (dict(tasks=("packing",)), "names no object"),
                     (dict(confusers=2.0), "confusers: must be a number in")):
        with pytest.raises(ValueError, match=msg):
            SceneGenConfig(out=str(tmp_path / "x"), **bad).validate()


def test_the_cli_makes_scenes_and_names_bad_input(tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "swim_flow.cli", "demos", "scenes", *a],  # noqa: E731
                                    capture_output=True, text=True, timeout=300)
    ok = run("--out", str(tmp_path / "s"), "--n", "2", "--task", "reaching", "--no-progress")
    assert ok.returncode == 0, ok.stderr[-1000:]
    assert "2 grounding scenes (reaching 2)" in ok.stdout
    bad = run("--out", str(tmp_path / "t"), "--n", "0")
    assert bad.returncode == 2 and "n: must be a positive integer" in bad.stderr


def test_training_with_scenes_trains_the_locator_and_records_them(scenes, tmp_path):
    pytest.importorskip("torch")
    from swim_demos.generate import GenerateConfig, generate
    from swim_vla.checkpoint import load_model, read_checkpoint
    from swim_vla.configuration_swim_vla import ConfigError
    from swim_vla.train import ResumeError, train

    demos = tmp_path / "demos"
    generate(GenerateConfig(out=str(demos), tasks=("packing",), conditions=1, workers=1, n_per_condition=2,
                            progress=False))
    base = {"locator.enabled": True, "locator.image_size": 32, "locator.channels": 8, "grounding.weight": 0.5,
            "train.log_every": 1, "train.batch_size": 2, "train.checkpoint_every": 2}
    with_scenes = tiny_config("swim_vla", **base, **{"train.grounding_scenes.path": str(scenes),
                                                     "train.grounding_scenes.batch_size": 4})
    res = train(with_scenes, tmp_path / "a", data_dir=demos, steps=3, progress=False)
    rows = list(csv.DictReader(open(tmp_path / "a" / "metrics.csv")))
    assert all(float(r["scene_px"]) > 0 for r in rows)  # packing names no target: only scenes ground
    conf, meta, _ = read_checkpoint(Path(res["policy"]), ("deployable",))
    assert meta["dataset_fingerprint"].endswith(f"+scenes:{GroundingScenes(scenes).fingerprint}")
    plain = train(tiny_config("swim_vla", **base), tmp_path / "b", data_dir=demos, steps=3, progress=False)
    assert not list(csv.DictReader(open(tmp_path / "b" / "metrics.csv")))[0]["scene_px"]

    a, _, _ = load_model(Path(res["policy"]), ("deployable",))
    b, _, _ = load_model(Path(plain["policy"]), ("deployable",))
    diff = max(float((pa - pb).detach().abs().max()) for (n, pa), (_, pb) in
               zip(a.locator.named_parameters(), b.locator.named_parameters()))  # noqa: B007
    assert diff > 1e-6  # the scenes' gradients reached the locator
    other = tmp_path / "other"
    generate_scenes(SceneGenConfig(out=str(other), n=4, seed=1), progress=False)
    moved = tiny_config("swim_vla", **base, **{"train.grounding_scenes.path": str(other),
                                              "train.grounding_scenes.batch_size": 4})
    with pytest.raises(ResumeError):  # other scenes: not the run it would resume
        train(moved, tmp_path / "a", data_dir=demos, steps=4, resume=True, progress=False)
    with pytest.raises(ConfigError, match="train.grounding_scenes: the scenes train the target locator"):
        tiny_config("swim_vla", **{"train.grounding_scenes.path": str(scenes)}).validate()
    with pytest.raises(ConfigError, match="train.grounding_scenes.path: .*does not exist"):
        train(tiny_config("swim_vla", **base, **{"train.grounding_scenes.path": str(tmp_path / "none")}),
              tmp_path / "c", data_dir=demos, steps=1, progress=False)
