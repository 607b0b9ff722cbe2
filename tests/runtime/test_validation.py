"""A table of bad dataflow files, each giving its specific error with file:line and key path."""

from __future__ import annotations

import json
import textwrap

import pytest

from swim_flow import cli
from swim_flow.dataflow import DATAFLOW_SCHEMA, DataflowError, load

GOOD = """\
name: ok
nodes:
  - id: src
    node: frame_source
    inputs: {tick: timer/hz/10}
  - id: sink
    node: count_sink
    params: {count: 3}
    inputs: {in: src/frame}
"""

CASES = [
    ("unknown top key", GOOD + "colour: red\n", 10, "colour", "unknown key 'colour'"),
    ("unknown node key", GOOD.replace("    node: count_sink", "    node: count_sink\n    priority: 3"), 8,
     "nodes[1].priority", "unknown key 'priority'"),
    ("unknown node type", GOOD.replace("count_sink", "nope_sink"), 7, "nodes[1].node", "unknown node type 'nope_sink'"),
    ("missing node", GOOD.replace("src/frame", "ghost/frame"), 9, "nodes[1].inputs.in", "names node 'ghost'"),
    ("missing output", GOOD.replace("src/frame", "src/video"), 9, "nodes[1].inputs.in", "names output 'video'"),
    ("duplicate id", GOOD.replace("id: sink", "id: src"), 6, "nodes[1].id", "duplicate node id 'src'"),
    ("param type", GOOD.replace("count: 3", "count: three"), 8, "nodes[1].params.count", "expected int"),
    ("param bound", GOOD.replace("count: 3", "count: -1"), 8, "nodes[1].params.count", "must be >= 0"),
    ("unknown param", GOOD.replace("count: 3", "cnt: 3"), 8, "nodes[1].params.cnt", "unknown parameter"),
    ("bad timer", GOOD.replace("timer/hz/10", "timer/hz/0"), 5, "nodes[0].inputs.tick", "bad timer"),
    ("timer unit", GOOD.replace("timer/hz/10", "timer/weeks/1"), 5, "nodes[0].inputs.tick", "bad timer"),
    ("wrong type nodes", "name: x\nnodes: {a: 1}\n", 2, "nodes", "wrong type"),
    ("wrong type env", GOOD.replace("    node: count_sink", "    node: count_sink\n    env: [1]"), 8,
     "nodes[1].env", "wrong type"),
    ("bad restart", GOOD.replace("    node: count_sink", "    node: count_sink\n    restart: always"), 8,
     "nodes[1].restart", "restart must be"),
    ("bad drop", GOOD.replace("{in: src/frame}", "{in: {source: src/frame, drop: middle}}"), 9,
     "nodes[1].inputs.in.drop", "not one of"),
    ("unknown port", GOOD.replace("{in: src/frame}", "{inn: src/frame}"), 9, "nodes[1].inputs.inn", "no input port 'inn'"),
    ("missing name", GOOD.replace("name: ok\n", ""), 1, "", "missing required key: 'name'"),
    ("duplicate key", GOOD.replace("    node: count_sink", "    node: count_sink\n    node: echo"), 8,
     "nodes[1].node", "duplicate key"),
]


@pytest.mark.parametrize("label,text,line,path,msg", CASES, ids=[c[0] for c in CASES])
def test_bad_file_reports_specific_error(tmp_path, label, text, line, path, msg):
    f = tmp_path / "flow.yaml"
    f.write_text(text)
    with pytest.raises(DataflowError) as ei:
        load(f)
    hits = [p for p in ei.value.problems if msg in p.message]
    assert hits, [str(p) for p in ei.value.problems]
    assert hits[0].path == path and hits[0].line == line and hits[0].file == str(f), str(hits[0])


def test_all_problems_reported_at_once_and_cli_exits_2(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    f.write_text(GOOD.replace("count_sink", "nope").replace("timer/hz/10", "timer/hz/x") + "extra: 1\n")
    rc = cli.main(["validate", str(f)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "3 problems" in err and "nope" in err and "timer/hz/x" in err and "extra" in err
    assert f"{f}:10: extra" in err


def test_good_file_and_typed_overrides(tmp_path, capsys):
    f = tmp_path / "ok.yaml"
    f.write_text(GOOD)
    assert cli.main(["validate", str(f)]) == 0
    df = load(f, ["sink.count=7", "src.width=32"])
    assert df.node("sink").params["count"] == 7 and df.node("src").params["width"] == 32
    with pytest.raises(DataflowError, match="expected int"):
        load(f, ["sink.count=many"])
    with pytest.raises(DataflowError, match="no node with id 'ghost'"):
        load(f, ["ghost.count=1"])
    # a cycle is fine
    cyc = GOOD.replace("    params: {count: 3}\n", "").replace("count_sink", "echo") + \
        "  - id: back\n    node: echo\n    inputs: {in: sink/out}\n"
    cyc = cyc.replace("{in: src/frame}", "{in: back/out}")
    f.write_text(cyc)
    assert [n.id for n in load(f).nodes] == ["src", "sink", "back"]


def test_example_validates_and_schema_is_json(capsys):
    assert cli.main(["validate", "dataflows/examples/pingpong.yaml"]) == 0
    assert cli.main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert schema["title"] == DATAFLOW_SCHEMA["title"] and "nodes" in schema["properties"]
    import jsonschema
    import yaml

    jsonschema.validate(yaml.safe_load(open("dataflows/examples/pingpong.yaml")), DATAFLOW_SCHEMA)


def test_nodes_and_graph_commands(capsys):
    assert cli.main(["nodes"]) == 0
    out = capsys.readouterr().out
    assert "frame_source" in out and "param  width: int = 64" in out and "output frame: image" in out
    assert cli.main(["graph", "dataflows/examples/pingpong.yaml"]) == 0
    g = capsys.readouterr().out
    assert g.startswith("flowchart LR") and "ping -- out → in --> pong" in g
    assert cli.main(["graph", "--format", "dot", "dataflows/examples/pingpong.yaml"]) == 0
    assert '"source" -> "ping"' in capsys.readouterr().out


def test_str_override_keeps_text(tmp_path):
    f = tmp_path / "ok.yaml"
    f.write_text(GOOD.replace("node: count_sink\n    params: {count: 3}", "node: echo\n    params: {mode: echo}")
                 .replace("{in: src/frame}", "{in: src/frame}"))
    assert load(f, ["sink.mode=invert"]).node("sink").params["mode"] == "invert"
    with pytest.raises(DataflowError, match="must be one of"):
        load(f, ["sink.mode=7"])


def test_broken_plugin_does_not_break_the_cli(monkeypatch, capsys):
    from importlib import metadata

    good = metadata.EntryPoint("hello", "json:dumps", "swim_flow.commands")  # callable, wrong signature
    bad = metadata.EntryPoint("broken", "no_such_module_xyz:register", "swim_flow.commands")
    monkeypatch.setattr(cli.metadata, "entry_points", lambda group: [bad, good])
    parser, failures = cli.build_parser()
    assert [n for n, _ in failures] == ["broken", "hello"]
    assert cli.main(["validate", "dataflows/examples/pingpong.yaml"]) == 0  # others still work
    assert cli.main(["broken"]) == 1
    err = capsys.readouterr().err
    assert "plugin no_such_module_xyz:register could not be loaded" in err and "Traceback" not in err
