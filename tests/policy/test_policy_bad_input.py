"""`swim-flow train` and checkpoint reading with bad input: one error line naming the file, exit 2."""

from __future__ import annotations

import json

import pytest

from swim_flow import cli
from swim_vla.checkpoint import FORMAT, FORMAT_VERSION, CheckpointError, read_checkpoint
from swim_vla.configuration_swim_vla import ConfigError, SwimVLAConfig

BOMB = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{n}: &{n} [{','.join(['*' + p] * 9)}]\n" for p, n in zip("abcdefgh", "bcdefghi"))


def _train_error(capsys, config, tmp_path) -> str:
    argv = ["train", "--config", str(config), "--data", str(tmp_path), "--out", str(tmp_path / "out")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.mark.parametrize("content,msg", [
    (None, "config file not found: {f}"),
    (b"name: swim_vla\nbogus: 1\n", "{f}: unknown key bogus (known: "),
    (b"name: swim_vla\n\xff\n", "{f}:2: not UTF-8 text: byte 0xff at offset 15"),
    (("name: x\n" + BOMB).encode(), "{f}: the document expands through its aliases"),
], ids=["missing", "unknown-key", "not-utf8", "alias-bomb"])
def test_train_config_errors_are_one_line(tmp_path, capsys, content, msg):
    f = tmp_path / "policy.yaml"
    if content is not None:
        f.write_bytes(content)
    with pytest.raises(ConfigError, match="^" + msg.format(f=f).replace("(", r"\(")):
        SwimVLAConfig.from_yaml(f)
    assert _train_error(capsys, f, tmp_path).startswith("swim-flow train: error: " + msg.format(f=f))


def test_train_refuses_a_missing_dataset_and_bad_steps(tmp_path, capsys):
    f = tmp_path / "policy.yaml"
    SwimVLAConfig(name="swim_vla").save_yaml(f)
    argv = ["train", "--config", str(f), "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]
    assert cli.main(argv) == 2
    assert capsys.readouterr().err == f"swim-flow train: error: --data {tmp_path / 'nope'}: no such dataset directory\n"
    assert cli.main(argv[:4] + [str(tmp_path), "--out", "o", "--steps", "0"]) == 2
    assert capsys.readouterr().err == "swim-flow train: error: --steps 0: must be a positive integer\n"


def _checkpoint_dir(tmp_path, meta: bytes, weights: bytes = b"not safetensors"):
    d = tmp_path / "ckpt"
    d.mkdir()
    (d / "model.safetensors").write_bytes(weights)
    (d / "config.json").write_text(SwimVLAConfig(name="swim_vla").to_json())
    (d / "meta.json").write_bytes(meta)
    return d


def test_checkpoint_json_and_weights_errors_name_the_file(tmp_path):
    d = _checkpoint_dir(tmp_path, b'{"format": "\xfe"}')
    with pytest.raises(CheckpointError, match=rf"^{d / 'meta.json'}:1: not UTF-8 text: byte 0xfe at offset 12"):
        read_checkpoint(d)
    (d / "meta.json").write_text('{"format": ')
    with pytest.raises(CheckpointError, match=rf"^{d / 'meta.json'}:1: invalid JSON"):
        read_checkpoint(d)
    (d / "meta.json").write_text(json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION, "kind": "deployable"}))
    with pytest.raises(CheckpointError, match=rf"^{d / 'model.safetensors'}: cannot read the weights"):
        read_checkpoint(d)
    (d / "config.json").write_bytes(b"\x00\x01")
    with pytest.raises(CheckpointError, match=rf"^{d / 'config.json'}:1: invalid JSON"):
        read_checkpoint(d)


def test_train_refuses_a_folder_that_is_no_dataset_before_making_its_output(tmp_path, capsys):
    """A refused dataset leaves nothing behind: the output folder (and its lock) is made only after
    the dataset opened."""
    f = tmp_path / "policy.yaml"
    SwimVLAConfig(name="swim_vla").save_yaml(f)
    (tmp_path / "empty").mkdir()
    out = tmp_path / "o"
    assert cli.main(["train", "--config", str(f), "--data", str(tmp_path / "empty"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swim-flow train: error: ") and str(tmp_path / "empty") in err, err
    assert not out.exists()
