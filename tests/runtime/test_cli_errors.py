"""One place for errors: every command's user error is one `swim-flow <cmd>: error:` line and
exit 2 (traceback only with --debug / SWIM_FLOW_DEBUG=1); a bug keeps its traceback."""

from __future__ import annotations

from importlib import metadata

import pytest

from swim_flow import cli

from flow_helpers import cli as run_cli


@pytest.fixture
def probe(monkeypatch):
    ep = metadata.EntryPoint("probe", "cli_plugin:register", "swim_flow.commands")
    monkeypatch.setattr(cli.metadata, "entry_points", lambda group: [ep])


def test_user_errors_are_one_line_and_exit_2(probe, capsys, monkeypatch):
    monkeypatch.delenv("SWIM_FLOW_DEBUG", raising=False)
    assert cli.main(["probe", "user"]) == 2
    assert capsys.readouterr().err == "swim-flow probe user: error: the input is wrong in a way the user can fix\n"
    assert cli.main(["probe", "path"]) == 2  # a missing file the user named
    assert capsys.readouterr().err == ("swim-flow probe path: error: /nonexistent/swim-flow-probe.yaml: "
                                       "No such file or directory\n")
    for argv, env in ((["--debug", "probe", "user"], None), (["probe", "user"], "1")):
        if env:
            monkeypatch.setenv("SWIM_FLOW_DEBUG", env)
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("Traceback (most recent call last):") and err.endswith(
            "swim-flow probe user: error: the input is wrong in a way the user can fix\n")


def test_a_bug_keeps_its_traceback(probe):
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["probe", "bug"])


def test_built_in_commands_report_the_same_way(tmp_path):
    r = run_cli("run", "dataflows/examples/pingpong.yaml", "--nodes", "ghost", "--no-record")
    assert r.returncode == 2 and r.stderr.splitlines()[-1] == (
        "swim-flow run: error: --nodes: unknown node ids: ghost (nodes: source, ping, pong, sink)")
    r = run_cli("run", "dataflows/examples/pingpong.yaml", "--run-id", "a/b*", "--no-record")
    assert r.returncode == 2 and "swim-flow run: error: run id 'a/b*' may only contain" in r.stderr
    assert "Traceback" not in r.stderr
