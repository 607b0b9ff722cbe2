"""`swim-flow world` with bad input, as a new user would try it: one error line, exit 2."""

from __future__ import annotations

import pytest

from spirob.scene import SceneSpec, SceneSpecError
from swim_flow import cli

BOMB = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{n}: &{n} [{','.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefgh", "bcdefghi"))


def _error(capsys, argv: list[str]) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err.strip()


def test_an_index_outside_the_split_is_refused(tmp_path, capsys):
    out = tmp_path / "x.png"
    err = _error(capsys, ["world", "render", "--task", "grasping", "--split", "test", "--index", "100000",
                          "--out", str(out)])
    assert err == ("swim-flow world render: error: --index 100000: the grasping test split has 100 conditions "
                   "(indices 0 to 99)")
    assert "indices 0 to 99" in _error(capsys, ["world", "render", "--task", "grasping", "--split", "test",
                                                "--index", "-1", "--out", str(out)])
    assert not out.exists()
    err = _error(capsys, ["world", "contact-sheet", "--per-task", "19", "--out", str(out)])
    assert "--per-task 19: the packing train split has 18 conditions" in err


@pytest.mark.parametrize("content,msg", [
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not UTF-8 text: byte 0x89 at offset 0"),
    (BOMB.encode(), "limit is 100000 nodes"),
    (b"task: [grasping", "invalid YAML"),
], ids=["binary", "alias-bomb", "bad-yaml"])
def test_a_spec_file_that_cannot_be_read_is_one_line(tmp_path, capsys, content, msg):
    spec = tmp_path / "scene.yaml"
    spec.write_bytes(content)
    with pytest.raises(SceneSpecError, match=msg):
        SceneSpec.load(spec)
    err = _error(capsys, ["world", "render", "--spec", str(spec), "--out", str(tmp_path / "x.png")])
    assert err.startswith(f"swim-flow world render: error: cannot read scene spec: {spec}") and msg in err
