"""``swim-flow world`` commands: sample (list / YAML), render (sampled / spec file), bad input."""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml

from spirob.cli import register
from spirob.sampling import sample_conditions
from spirob.scene import SceneSpec


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="swim-flow")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_sample_lists_the_split(capsys):
    assert run(["world", "sample", "--task", "grasping", "--split", "test", "--n", "3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    specs = sample_conditions("grasping", "test", n=3)
    assert len(lines) == 3
    for line, spec in zip(lines, specs):
        assert line.startswith(spec.condition_id) and spec.instruction in line


def test_sample_writes_yaml_specs(tmp_path):
    assert run(["world", "sample", "--task", "packing", "--split", "train", "--n", "4", "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("*.yaml"))
    assert [f.stem for f in files] == [f"packing-train-{i:04d}" for i in range(4)]
    assert [SceneSpec.load(f) for f in files] == sample_conditions("packing", "train", n=4)


def test_render_sampled_and_from_spec_file(tmp_path):
    import matplotlib.image

    out = tmp_path / "scene.png"
    assert run(["world", "render", "--task", "reaching", "--split", "test", "--index", "2", "--out", str(out)]) == 0
    img = matplotlib.image.imread(out)
    assert img.shape[:2] == (256, 256)
    spec_file = tmp_path / "spec.yaml"
    sample_conditions("reaching", "test", n=3)[2].save(spec_file)
    out2 = tmp_path / "from_file.png"
    assert run(["world", "render", "--spec", str(spec_file), "--out", str(out2)]) == 0
    assert np.array_equal(matplotlib.image.imread(out2), img)
    out3 = tmp_path / "curled.png"
    assert run(["world", "render", "--spec", str(spec_file), "--out", str(out3), "--hold", "0.1", "0", "--steps", "10"]) == 0
    assert not np.array_equal(matplotlib.image.imread(out3), img)


def test_bad_spec_file_names_the_field(tmp_path, capsys):
    data = sample_conditions("grasping", "train", n=1)[0].to_dict()
    data["objects"][0]["colour"] = "purple"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert run(["world", "render", "--spec", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    assert "objects[0].colour" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_parser_rejects_unknown_task():
    with pytest.raises(SystemExit):
        run(["world", "sample", "--task", "juggling", "--split", "train"])


def _console_script() -> str | None:
    from pathlib import Path

    exe = Path(sys.executable).parent / "swim-flow"
    return str(exe) if exe.exists() else shutil.which("swim-flow")


@pytest.mark.skipif(
    importlib.util.find_spec("swim_flow.cli") is None or _console_script() is None,
    reason="the swim-flow console script is not available yet",
)
def test_console_script_world_sample():
    exe = _console_script()
    res = subprocess.run([exe, "world", "sample", "--task", "reaching", "--split", "train", "--n", "2"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "reaching-train-0001" in res.stdout
