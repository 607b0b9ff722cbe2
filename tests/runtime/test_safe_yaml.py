"""safe_yaml: user files that are not UTF-8, alias bombs, recursion and deep nesting are refused
with one line naming the file (and line); ordinary YAML, aliases included, loads as usual."""

from __future__ import annotations

import pytest

from swim_flow import cli, safe_yaml
from swim_flow.errors import UserError

#: "billion laughs": 9 levels of 9 aliases, 383 bytes, 9**9 (387 million) strings when expanded
BOMB = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{n}: &{n} [{','.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefgh", "bcdefghi"))


def test_alias_bomb_is_refused_naming_the_limit(tmp_path):
    assert len(BOMB) < 500
    f = tmp_path / "bomb.yaml"
    f.write_text(BOMB)
    with pytest.raises(safe_yaml.UserFileError, match=r"expands through its aliases .* more than 100000 nodes.*"
                                                      r"limit is 100000") as ei:
        safe_yaml.load(f)
    assert str(ei.value).startswith(f"{f}: ") and isinstance(ei.value, UserError)
    # the limit is a parameter, and an ordinary document with aliases passes
    ok = "base: &b {x: 1, y: [1, 2]}\nleft: *b\nright: *b\n"
    assert safe_yaml.loads(ok) == {"base": {"x": 1, "y": [1, 2]}, "left": {"x": 1, "y": [1, 2]},
                                   "right": {"x": 1, "y": [1, 2]}}
    # the map, 3 keys, and 3 uses of {x: 1, y: [1, 2]} (map, x, 1, y, list, 1, 2)
    assert safe_yaml.check_expansion(safe_yaml.compose(ok), "ok") == 1 + 3 + 3 * 7
    with pytest.raises(safe_yaml.UserFileError, match="more than 20 nodes"):
        safe_yaml.loads(ok, "ok", max_nodes=20)


def test_recursive_alias_and_deep_nesting_are_refused():
    with pytest.raises(safe_yaml.UserFileError, match=r"^x.yaml:2: an alias refers to a node that contains it"):
        safe_yaml.loads("top: 1\nloop: &l [1, *l]\n", "x.yaml")
    for depth in (150, 3000):  # past MAX_DEPTH, and past Python's recursion limit in PyYAML itself
        with pytest.raises(safe_yaml.UserFileError, match="nested too deeply"):
            safe_yaml.loads("[" * depth + "]" * depth, "deep.yaml")


def test_non_utf8_and_binary_files_give_file_line_and_offset(tmp_path):
    f = tmp_path / "flow.yaml"
    f.write_bytes(b"name: x\nnodes: \xff\xfe\n")
    with pytest.raises(safe_yaml.UserFileError, match=r"flow.yaml:2: not UTF-8 text: byte 0xff at offset 15"):
        safe_yaml.load(f)
    f.write_bytes(b"name: x\x00\x01")  # valid UTF-8 but not text
    with pytest.raises(safe_yaml.UserFileError, match=r"flow.yaml:1: not a text file: control character #x0000"):
        safe_yaml.load(f)
    f.write_bytes("\ufeffname: x\n".encode())  # a BOM is fine
    assert safe_yaml.load(f) == {"name": "x"}
    with pytest.raises(safe_yaml.UserFileError, match="larger than 1 MiB"):
        f.write_bytes(b"#" * (1024 * 1024 + 1))
        safe_yaml.read_text(f, max_bytes=1024 * 1024)
    with pytest.raises(safe_yaml.UserFileError, match="cannot read: No such file"):
        safe_yaml.load(tmp_path / "missing.yaml")


def test_json_files_get_the_same_text_checks(tmp_path):
    f = tmp_path / "meta.json"
    f.write_bytes(b'{"a": 1}')
    assert safe_yaml.load_json(f) == {"a": 1}
    f.write_bytes(b'{"a":\n "\xc3"}')
    with pytest.raises(safe_yaml.UserFileError, match=r"meta.json:2: not UTF-8 text: byte 0xc3 at offset 8"):
        safe_yaml.load_json(f)
    f.write_bytes(b'{"a": 1,\n}')
    with pytest.raises(safe_yaml.UserFileError, match=r"meta.json:2: invalid JSON"):
        safe_yaml.load_json(f)
    f.write_bytes(b"[" * 100_000)
    with pytest.raises(safe_yaml.UserFileError, match="nested too deeply"):
        safe_yaml.load_json(f)


@pytest.mark.parametrize("content,msg", [
    (b"\x7fELF\x02\x01\x01\x00\x00\x00\xff\x8e", "not UTF-8 text: byte 0xff at offset 10"),
    (BOMB.encode(), "limit is 100000 nodes"),
], ids=["binary", "alias-bomb"])
def test_validate_refuses_in_one_line_with_exit_2(tmp_path, capsys, content, msg):
    f = tmp_path / "flow.yaml"
    f.write_bytes(content)
    assert cli.main(["validate", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"{f}:") and msg in err, err
    assert "Traceback" not in err

