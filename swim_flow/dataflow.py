"""Dataflow files: loading with line numbers, JSON Schema, full validation, ``--set`` overrides.

Validation reports *every* problem at once as ``file:line: key.path: message`` so a user can
fix a file in one pass; the CLI exits 2 when there are any.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from . import registry, safe_yaml
from .errors import UserError
from .transport import DEFAULT_LEASE_MS
from .spec import NodeSpec, build_params, param_type

ID_RE = r"^[A-Za-z0-9_][A-Za-z0-9_-]*$"
_ID = re.compile(ID_RE)
_TIMER = re.compile(r"^timer/(hz|millis|secs)/([0-9]+(\.[0-9]+)?)$")
DROP_POLICIES = ("oldest", "newest")

_STR_LIST = {"type": "array", "items": {"type": "string"}}
#: JSON Schema of the dataflow format (``swim-flow schema``); semantic checks come on top.
DATAFLOW_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://swim-flow.dev/schema/dataflow.json",
    "title": "swim-flow dataflow",
    "type": "object",
    "additionalProperties": False,
    "required": ["name", "nodes"],
    "properties": {
        "name": {"type": "string", "pattern": ID_RE, "description": "Dataflow name (used for run ids and recordings)."},
        "description": {"type": "string"},
        "nodes": {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/node"}},
        "zenoh": {
            "type": "object", "additionalProperties": False,
            "description": "Transport settings. Default: peer mode, no multicast scouting, tcp/127.0.0.1 only.",
            "properties": {
                "mode": {"enum": ["peer", "client"]},
                "listen": {**_STR_LIST, "description": "Extra endpoints the launcher listens on (e.g. tcp/0.0.0.0:7447 for other hosts)."},
                "connect": {**_STR_LIST, "description": "Endpoints every process connects to (a zenohd router or another host's launcher)."},
                "node_listen": {**_STR_LIST, "description": "Endpoints each node listens on (port 0 = pick a free one)."},
                "multicast_scouting": {"type": "boolean"},
                "congestion_control": {"enum": ["block", "drop"]},
                "lease_s": {"type": "number", "exclusiveMinimum": 0,
                            "description": "A link silent for this long is closed: a frozen host or a dropped "
                                           "link is noticed within it (default 2; Zenoh's own default is 10)."},
            },
        },
        "recording": {
            "type": "object", "additionalProperties": False,
            "properties": {
                "enabled": {"type": "boolean"},
                "path": {"type": "string", "description": "Output .rrd (default <dir>/<name>-<timestamp>.rrd)."},
                "dir": {"type": "string"},
                "blueprint": {"type": "string", "pattern": r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$",
                              "description": "module:function returning the recording's Rerun blueprint (default: one view per topic)."},
                "jpeg_quality": {"type": "integer", "minimum": 0, "maximum": 100,
                                 "description": "Record RGB images as JPEG of this quality (0 = raw pixels, the default)."},
            },
        },
        "stop": {
            "type": "object", "additionalProperties": False,
            "properties": {
                "grace_s": {"type": "number", "minimum": 0, "description": "Time between STOP and SIGTERM."},
                "ready_timeout_s": {"type": "number", "exclusiveMinimum": 0},
            },
        },
    },
    "$defs": {
        "node": {
            "type": "object", "additionalProperties": False, "required": ["id", "node"],
            "properties": {
                "id": {"type": "string", "pattern": ID_RE},
                "node": {"type": "string", "description": "Built-in node name, dotted module path or .py file."},
                "description": {"type": "string"},
                "params": {"type": "object"},
                "inputs": {"type": "object", "additionalProperties": {"$ref": "#/$defs/input"}},
                "outputs": _STR_LIST,
                "env": {"type": "object", "additionalProperties": {"type": ["string", "number", "boolean"]}},
                "restart": {"$ref": "#/$defs/restart"},
                "finishes_run": {"type": "boolean", "description": "The run ends when all such nodes are done."},
                "nice": {"type": "integer", "minimum": -20, "maximum": 19,
                         "description": "Scheduling niceness of the node's process (negative: more CPU under load, e.g. a control loop; needs CAP_SYS_NICE, else a warning)."},
            },
        },
        "input": {
            "description": "node/output, timer/hz/N, timer/millis/N, or the long form.",
            "anyOf": [
                {"type": "string", "pattern": r"^([A-Za-z0-9_][A-Za-z0-9_-]*/[A-Za-z0-9_][A-Za-z0-9_-]*|timer/(hz|millis|secs)/[0-9.]+)$"},
                {
                    "type": "object", "additionalProperties": False, "required": ["source"],
                    "properties": {
                        "source": {"type": "string"},
                        "queue_size": {"type": "integer", "minimum": 1},
                        "drop": {"enum": list(DROP_POLICIES), "description": "Which message to drop when the queue is full."},
                    },
                },
            ],
        },
        "restart": {
            "anyOf": [
                {"enum": ["never", "on-failure"]},
                {
                    "type": "object", "additionalProperties": False,
                    "properties": {
                        "policy": {"enum": ["never", "on-failure"]},
                        "max_restarts": {"type": "integer", "minimum": 0},
                        "backoff_s": {"type": "number", "minimum": 0},
                    },
                },
            ],
        },
    },
}


@dataclass
class Problem:
    """One validation problem with its location."""

    file: str
    line: int | None
    path: str
    message: str

    def __str__(self) -> str:
        loc = f"{self.file}:{self.line}" if self.line else self.file
        return f"{loc}: {self.path + ': ' if self.path else ''}{self.message}"


class DataflowError(UserError):
    """Raised with all problems of a dataflow file."""

    def __init__(self, problems: list[Problem]) -> None:
        super().__init__("\n".join(map(str, problems)))
        self.problems = problems


@dataclass
class InputSpec:
    port: str
    source: str  # the YAML string
    node: str | None = None  # upstream node id (None for timers)
    output: str | None = None
    period_s: float | None = None  # timers
    queue_size: int = 10
    drop: str = "oldest"


@dataclass
class RestartPolicy:
    policy: str = "never"
    max_restarts: int = 3
    backoff_s: float = 0.5


@dataclass
class NodeConfig:
    id: str
    node: str
    ref: registry.NodeRef | None
    spec: NodeSpec | None
    params: dict[str, Any]
    inputs: dict[str, InputSpec]
    outputs: list[str]
    env: dict[str, str]
    restart: RestartPolicy
    finishes_run: bool
    nice: int = 0
    line: int | None = None


@dataclass
class ZenohSettings:
    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    node_listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast_scouting: bool = False
    congestion_control: str = "block"
    lease_s: float = DEFAULT_LEASE_MS / 1000


@dataclass
class RecordingSettings:
    enabled: bool = True
    jpeg_quality: int = 0
    blueprint: str | None = None
    path: str | None = None
    dir: str = "recordings"


@dataclass
class StopSettings:
    grace_s: float = 2.0
    ready_timeout_s: float = 30.0


@dataclass
class Dataflow:
    name: str
    path: Path
    nodes: list[NodeConfig]
    zenoh: ZenohSettings
    recording: RecordingSettings
    stop: StopSettings
    description: str = ""

    def node(self, node_id: str) -> NodeConfig:
        return next(n for n in self.nodes if n.id == node_id)

    def downstream(self, node_id: str) -> list[str]:
        """Ids of nodes with an input fed by ``node_id``."""
        return [n.id for n in self.nodes if any(i.node == node_id for i in n.inputs.values())]


# --------------------------------------------------------------------------- YAML with lines
def _to_python(node: yaml.Node, path: tuple, lines: dict[tuple, int], dups: list[tuple[tuple, int]]) -> Any:
    lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        out: dict[Any, Any] = {}
        for k, v in node.value:
            key = yaml.safe_load(yaml.serialize(k)) if not isinstance(k, yaml.ScalarNode) else _scalar(k)
            if key in out:
                dups.append((path + (key,), k.start_mark.line + 1))
            lines[path + (key,)] = k.start_mark.line + 1
            out[key] = _to_python(v, path + (key,), lines, dups)
            lines[path + (key,)] = k.start_mark.line + 1
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_to_python(v, path + (i,), lines, dups) for i, v in enumerate(node.value)]
    return _scalar(node)


def _scalar(node: yaml.ScalarNode) -> Any:
    return yaml.safe_load(yaml.serialize(node))


def fmt_path(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def parse_timer(src: str) -> float | None:
    """Period in seconds of ``timer/hz/N`` / ``timer/millis/N`` / ``timer/secs/N``; None if not a timer."""
    m = _TIMER.match(src)
    if not m:
        return None
    unit, val = m.group(1), float(m.group(2))
    if val <= 0:
        raise ValueError("timer value must be > 0")
    return {"hz": 1.0 / val if val else 0, "millis": val / 1000.0, "secs": val}[unit]


# --------------------------------------------------------------------------- loading
def load(path: str | Path, overrides: list[str] | None = None) -> Dataflow:
    """Load and fully validate a dataflow file; raises :class:`DataflowError` with all problems."""
    path = Path(path)
    fname = str(path)
    problems: list[Problem] = []
    try:  # UTF-8 text, valid YAML, no alias bomb (safe_yaml.MAX_NODES nodes at most)
        root = safe_yaml.compose(safe_yaml.read_text(path), fname)
    except safe_yaml.UserFileError as exc:
        raise DataflowError([Problem(fname, exc.line, "", exc.detail)]) from None
    if root is None:
        raise DataflowError([Problem(fname, 1, "", "file is empty")])
    lines: dict[tuple, int] = {}
    dups: list[tuple[tuple, int]] = []
    data = _to_python(root, (), lines, dups)

    def where(p: tuple) -> int | None:
        while p and p not in lines:
            p = p[:-1]
        return lines.get(p)

    def add(p: tuple, msg: str) -> None:
        problems.append(Problem(fname, where(p), fmt_path(p), msg))

    for p, line in dups:
        problems.append(Problem(fname, line, fmt_path(p), "duplicate key"))
    if not isinstance(data, dict):
        raise DataflowError([Problem(fname, 1, "", "a dataflow must be a mapping with `name` and `nodes`")])

    _schema_problems(data, add)

    if overrides:
        _apply_overrides(data, overrides, problems, fname)

    nodes_raw = data.get("nodes") if isinstance(data.get("nodes"), list) else []
    ids: dict[str, int] = {}
    nodes: list[NodeConfig] = []
    for i, nraw in enumerate(nodes_raw):
        if not isinstance(nraw, dict) or not isinstance(nraw.get("id"), str):
            continue
        nid = nraw["id"]
        if nid in ids:
            add(("nodes", i, "id"), f"duplicate node id {nid!r} (first defined at nodes[{ids[nid]}])")
            continue
        ids[nid] = i
        nodes.append(_node_config(nraw, i, path.parent, add, lines))

    # graph checks: inputs name existing nodes and their outputs
    by_id = {n.id: n for n in nodes}
    for n in nodes:
        i = ids[n.id]
        for port, inp in n.inputs.items():
            if inp.node is None:
                continue
            p = ("nodes", i, "inputs", port)
            up = by_id.get(inp.node)
            if up is None:
                add(p, f"input {port!r} names node {inp.node!r}, which is not in this dataflow (nodes: {', '.join(by_id)})")
            elif inp.output not in up.outputs:
                add(p, f"input {port!r} names output {inp.output!r} of node {inp.node!r}, "
                       f"which has outputs: {', '.join(up.outputs) or 'none'}")
    bp = (data.get("recording") or {}).get("blueprint") if isinstance(data.get("recording"), dict) else None
    if isinstance(bp, str) and ":" in bp:
        why = _blueprint_problem(bp, path.parent)
        if why:
            add(("recording", "blueprint"), why)
    if problems:
        raise DataflowError(problems)
    z = data.get("zenoh") or {}
    r = data.get("recording") or {}
    s = data.get("stop") or {}
    return Dataflow(
        name=data["name"], path=path, nodes=nodes, description=data.get("description", ""),
        zenoh=ZenohSettings(**{k: v for k, v in z.items()}),
        recording=RecordingSettings(**r), stop=StopSettings(**{k: float(v) for k, v in s.items()}),
    )


def _blueprint_problem(ref: str, base_dir: Path) -> str | None:
    """Why ``module:function`` cannot serve as the recording's blueprint factory (None if it can).

    The module is looked up as the recorder will: with the dataflow's folder on the path.
    """
    import importlib
    import sys

    mod, _, fn = ref.partition(":")
    sys.path.insert(0, str(base_dir.resolve()))
    try:
        obj = getattr(importlib.import_module(mod), fn, None)
    except Exception as exc:
        return f"blueprint module {mod!r} cannot be imported: {type(exc).__name__}: {exc}"
    finally:
        sys.path.remove(str(base_dir.resolve()))
    return None if callable(obj) else f"{mod!r} has no function {fn!r}"


def _schema_problems(data: dict, add) -> None:
    import jsonschema

    schema = _strict_schema()
    validator = jsonschema.Draft202012Validator(schema)
    for err in sorted(validator.iter_errors(data), key=lambda e: list(map(str, e.absolute_path))):
        p = tuple(err.absolute_path)
        msg = err.message
        if err.validator == "additionalProperties":
            extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
            for k in extra:
                known = ", ".join(err.schema.get("properties", {}))
                add(p + (k,), f"unknown key {k!r} (allowed: {known})")
            continue
        if err.validator == "type":
            msg = f"wrong type: expected {err.validator_value}, got {type(err.instance).__name__} {err.instance!r}"
        elif err.validator == "pattern":
            msg = f"{err.instance!r} is not valid here (expected pattern {err.validator_value})"
        elif err.validator == "enum":
            msg = f"{err.instance!r} is not one of {err.validator_value}"
        elif err.validator == "required":
            msg = f"missing required key: {msg.split(' ')[0]}"
        add(p, msg)


def _strict_schema() -> dict:
    """The published schema with string-or-object unions flattened, so jsonschema reports the
    object errors directly (string forms are checked semantically, with better messages)."""
    import copy

    s = copy.deepcopy(DATAFLOW_SCHEMA)
    for name in ("input", "restart"):
        obj = s["$defs"][name]["anyOf"][1]
        s["$defs"][name] = {**obj, "type": ["string", "object"]}
    return s


def _node_config(nraw: dict, i: int, base: Path, add, lines) -> NodeConfig:
    nid = nraw["id"]
    ref = spec = None
    node_name = nraw.get("node")
    if isinstance(node_name, str):
        try:
            ref = registry.resolve(node_name, base)
            spec, _ = registry.load_spec(ref)
        except registry.NodeResolveError as exc:
            add(("nodes", i, "node"), str(exc))
    params = nraw.get("params") or {}
    if spec is not None and isinstance(params, dict):
        _, perrs = build_params(spec.params, params)
        for e in perrs:
            add(("nodes", i, "params", e.key.split("[")[0]) if e.key in params else ("nodes", i, "params"),
                f"parameter {e.key}: {e.msg}")
    # inputs
    inputs: dict[str, InputSpec] = {}
    named: set[str] = set(nraw.get("inputs") or {}) if isinstance(nraw.get("inputs"), dict) else set()
    for port, src in (nraw.get("inputs") or {}).items() if isinstance(nraw.get("inputs"), dict) else []:
        p = ("nodes", i, "inputs", port)
        qsize, drop = 10, "oldest"
        if isinstance(src, dict):
            qsize = src.get("queue_size", 10) if isinstance(src.get("queue_size"), int) else 10
            drop = src.get("drop", "oldest")
            src = src.get("source")
        if not isinstance(src, str):
            continue  # the schema already reported it
        if spec is not None and not spec.dynamic_inputs and port not in spec.inputs:
            add(p, f"node {node_name!r} has no input port {port!r} (inputs: {', '.join(spec.inputs) or 'none'})")
        inp = InputSpec(port=port, source=src, queue_size=qsize, drop=drop)
        if src.startswith("timer/"):
            try:
                inp.period_s = parse_timer(src)
            except ValueError as exc:
                add(p, f"bad timer {src!r}: {exc}")
                continue
            if inp.period_s is None:
                add(p, f"bad timer {src!r}: use timer/hz/N, timer/millis/N or timer/secs/N with N > 0")
                continue
            if spec is not None and port in spec.inputs and not spec.inputs[port].timer:
                add(p, f"input {port!r} expects messages, not a timer")
        else:
            parts = src.split("/")
            if len(parts) != 2 or not all(_ID.match(x) for x in parts):
                add(p, f"bad input source {src!r}: expected <node>/<output> or timer/hz/N")
                continue
            inp.node, inp.output = parts
            if inp.node == nid:
                pass  # self-loops are allowed like any cycle
            if spec is not None and port in spec.inputs and spec.inputs[port].timer:
                add(p, f"input {port!r} is a timer input; give timer/hz/N or timer/millis/N")
        inputs[port] = inp
    if spec is not None:
        for port, pdecl in spec.inputs.items():
            if not pdecl.optional and port not in named:
                add(("nodes", i, "inputs"), f"required input {port!r} is not connected")
    # outputs
    outs_raw = nraw.get("outputs")
    if isinstance(outs_raw, list):
        outputs = [o for o in outs_raw if isinstance(o, str)]
        for j, o in enumerate(outputs):
            if not _ID.match(o):
                add(("nodes", i, "outputs", j), f"bad output name {o!r}")
            elif spec is not None and not spec.dynamic_outputs and o not in spec.outputs:
                add(("nodes", i, "outputs", j),
                    f"node {node_name!r} has no output {o!r} (outputs: {', '.join(spec.outputs) or 'none'})")
    else:
        outputs = list(spec.outputs) if spec is not None else []
    # restart
    rraw = nraw.get("restart", "never")
    restart = RestartPolicy()
    if isinstance(rraw, str):
        if rraw not in ("never", "on-failure"):
            add(("nodes", i, "restart"), f"restart must be 'never' or 'on-failure', got {rraw!r}")
        else:
            restart.policy = rraw
    elif isinstance(rraw, dict):
        restart = RestartPolicy(policy=rraw.get("policy", "on-failure"),
                                max_restarts=rraw.get("max_restarts", 3), backoff_s=float(rraw.get("backoff_s", 0.5)))
    env = {str(k): str(v) for k, v in (nraw.get("env") or {}).items()} if isinstance(nraw.get("env"), dict) else {}
    return NodeConfig(id=nid, node=str(node_name), ref=ref, spec=spec, params=dict(params) if isinstance(params, dict) else {},
                      inputs=inputs, outputs=outputs, env=env, restart=restart,
                      finishes_run=bool(nraw.get("finishes_run", False)), line=lines.get(("nodes", i)),
                      nice=nraw.get("nice", 0) if isinstance(nraw.get("nice", 0), int) else 0)


def _apply_overrides(data: dict, overrides: list[str], problems: list[Problem], fname: str) -> None:
    """Apply ``node.param=value`` strings, typing each value by the node's parameter schema."""
    nodes = {n.get("id"): n for n in data.get("nodes") or [] if isinstance(n, dict)}
    for ov in overrides:
        where = f"--set {ov}"
        if "=" not in ov or "." not in ov.split("=", 1)[0]:
            problems.append(Problem(fname, None, where, "expected --set <node>.<param>=<value>"))
            continue
        key, raw = ov.split("=", 1)
        nid, pname = key.split(".", 1)
        if nid not in nodes:
            problems.append(Problem(fname, None, where, f"no node with id {nid!r} (nodes: {', '.join(map(str, nodes))})"))
            continue
        try:
            value = safe_yaml.loads(raw, where) if raw.strip() else ""
        except safe_yaml.UserFileError:
            value = raw
        tp = None
        try:
            ref = registry.resolve(str(nodes[nid].get("node")), Path(fname).parent)
            spec, _ = registry.load_spec(ref)
            tp = param_type(spec.params, pname)
        except registry.NodeResolveError:
            pass
        if tp is str or (value is not None and not isinstance(value, (list, dict)) and "str" in str(tp)
                         and not isinstance(value, str) and "int" not in str(tp) and "float" not in str(tp)):
            value = raw  # a str parameter keeps the text as written (e.g. --set cam.device=0)
        params = nodes[nid].setdefault("params", {})
        if isinstance(params, dict):
            params[pname] = value
