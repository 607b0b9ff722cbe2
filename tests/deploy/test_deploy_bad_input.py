"""`swim-flow eval --policy DIR` on something that is not a checkpoint: one error line, exit 2."""

from __future__ import annotations

from swim_flow import cli


def _eval_error(capsys, policy, tmp_path) -> str:
    assert cli.main(["eval", "--policy", str(policy), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
    return err.strip()


def test_eval_refuses_a_directory_that_is_not_a_checkpoint(tmp_path, capsys):
    d = tmp_path / "runs"
    d.mkdir()
    (d / "notes.txt").write_text("not a policy")
    assert _eval_error(capsys, d, tmp_path) == \
        f"swim-flow eval: error: {d}: not a SWIM-VLA checkpoint (missing model.safetensors)"
    for name in ("model.safetensors", "config.json"):
        (d / name).write_bytes(b"x")
    (d / "meta.json").write_bytes(b"\x80 binary")
    assert _eval_error(capsys, d, tmp_path) == \
        f"swim-flow eval: error: {d / 'meta.json'}:1: not UTF-8 text: byte 0x80 at offset 0 " \
        "(is it the right file? binary files cannot be read)"
    assert _eval_error(capsys, tmp_path / "nope", tmp_path) == \
        f"swim-flow eval: error: --policy {tmp_path / 'nope'}: no such checkpoint directory"
