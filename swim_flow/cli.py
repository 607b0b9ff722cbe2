"""``swim-flow`` command line: validate, run, nodes, graph, schema, view, plus plugin command groups.

Plugins register through the entry-point group ``swim_flow.commands``; each value is a
``register(subparsers)`` callable. A plugin that fails to import does not break the other
commands: it gets a placeholder command that explains the failure when invoked.

Errors, for every command in one place (:func:`run_command`): a user error
(:class:`swim_flow.errors.UserError` and its subclasses, or a missing/unreadable path) prints
``swim-flow <command>: error: <message>`` and exits 2, like a bad option does; any other exception
is a bug and keeps its traceback. ``swim-flow --debug ...`` or ``SWIM_FLOW_DEBUG=1`` shows the
traceback of user errors as well.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from importlib import metadata
from pathlib import Path

from . import errors

EXIT_INVALID = errors.EXIT_USER_ERROR


def _load(path: str, overrides: list[str] | None = None):
    from .dataflow import DataflowError, load

    try:
        return load(path, overrides)
    except DataflowError as exc:
        n = len(exc.problems)
        if n == 1:  # one line, starting with file:line
            print(exc.problems[0], file=sys.stderr)
        else:
            print(f"{path}: {n} problems:", file=sys.stderr)
            for p in exc.problems:
                print(f"  {p}", file=sys.stderr)
        raise SystemExit(EXIT_INVALID) from None


def cmd_validate(args: argparse.Namespace) -> int:
    bad = 0
    for f in args.files:
        try:
            df = _load(f, args.set)
        except SystemExit:
            bad += 1
            continue
        print(f"{f}: ok ({len(df.nodes)} nodes: {', '.join(n.id for n in df.nodes)})")
    return EXIT_INVALID if bad else 0


def cmd_run(args: argparse.Namespace) -> int:
    from .launcher import Launcher, RunOptions

    df = _load(args.file, args.set)
    only = [x for x in args.nodes.split(",") if x] if args.nodes else None
    if only:
        unknown = sorted(set(only) - {n.id for n in df.nodes})
        if unknown:
            raise errors.UserError(f"--nodes: unknown node ids: {', '.join(unknown)} "
                                   f"(nodes: {', '.join(n.id for n in df.nodes)})")
    df.zenoh.listen += args.listen
    df.zenoh.connect += args.connect
    if args.node_listen:
        df.zenoh.node_listen = list(args.node_listen)
    opts = RunOptions(stop_after=args.stop_after, record=args.record, no_record=args.no_record,
                      quiet=args.quiet, only=only, run_id=args.run_id, summary=args.summary)
    try:
        launcher = Launcher(df, opts)
    except ValueError as exc:  # a bad --run-id
        raise errors.UserError(str(exc)) from None
    return launcher.run()


def cmd_nodes(args: argparse.Namespace) -> int:
    from . import registry
    from .spec import describe_params

    names = args.names or registry.builtin_names()
    rows = []
    for name in names:
        try:
            spec, _ = registry.load_spec(registry.resolve(name, Path.cwd()))
        except registry.NodeResolveError as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            continue
        rows.append((name, spec))
    if args.json:
        print(json.dumps([{"name": n, "description": s.description,
                           "params": describe_params(s.params),
                           "inputs": {k: p.describe() for k, p in s.inputs.items()},
                           "outputs": {k: p.describe() for k, p in s.outputs.items()}} for n, s in rows],
                         indent=2, default=str))
        return 0
    for name, spec in rows:
        print(f"{name}: {spec.description}")
        for r in describe_params(spec.params):
            c = f" [{r['constraints']}]" if r["constraints"] else ""
            print(f"    param  {r['name']}: {r['type']} = {r['default']!r}{c}  {r['help']}")
        for k, p in spec.inputs.items():
            print(f"    input  {k}: {p.describe()}")
        if spec.dynamic_inputs:
            print("    input  <any name>")
        for k, p in spec.outputs.items():
            print(f"    output {k}: {p.describe()}")
        print()
    return 0


def graph_text(df, fmt: str = "mermaid") -> str:
    """A Mermaid (default) or DOT picture of the dataflow; timers appear as their own nodes."""
    lines: list[str] = []
    if fmt == "dot":
        lines.append(f'digraph "{df.name}" {{')
        lines.append("  rankdir=LR;")
        for n in df.nodes:
            shape = "doubleoctagon" if n.finishes_run else "box"
            lines.append(f'  "{n.id}" [shape={shape}, label="{n.id}\\n({n.node})"];')
            for port, i in n.inputs.items():
                if i.node is None:
                    t = f"{n.id}_{port}_timer"
                    lines.append(f'  "{t}" [shape=plaintext, label="{i.source}"];')
                    lines.append(f'  "{t}" -> "{n.id}" [label="{port}"];')
                else:
                    lines.append(f'  "{i.node}" -> "{n.id}" [label="{i.output} -> {port}"];')
        lines.append("}")
    else:
        lines.append("flowchart LR")
        for n in df.nodes:
            lines.append(f'  {n.id}{"([" if n.finishes_run else "["}"{n.id}<br/><small>{n.node}</small>"{"])" if n.finishes_run else "]"}')
            for port, i in n.inputs.items():
                if i.node is None:
                    t = f"{n.id}_{port}_timer"
                    lines.append(f'  {t}{{{{"{i.source}"}}}} -- {port} --> {n.id}')
                else:
                    lines.append(f"  {i.node} -- {i.output} → {port} --> {n.id}")
    return "\n".join(lines) + "\n"


def _emit(text: str, output: str | None) -> int:
    """Write a generated document to ``output`` (reporting it), or to stdout."""
    if output:
        Path(output).write_text(text)
        print(f"wrote {output}")
    else:
        sys.stdout.write(text)
    return 0


def cmd_graph(args: argparse.Namespace) -> int:
    df = _load(args.file, args.set)
    return _emit(graph_text(df, args.format), args.output)


def cmd_schema(args: argparse.Namespace) -> int:
    from .dataflow import DATAFLOW_SCHEMA

    return _emit(json.dumps(DATAFLOW_SCHEMA, indent=2) + "\n", args.output)


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="override a node parameter (typed by the node's parameter schema); repeatable")


def build_parser() -> tuple[argparse.ArgumentParser, list[tuple[str, str]]]:
    parser = argparse.ArgumentParser(
        prog="swim-flow",
        description="Run YAML dataflows of node processes over Zenoh, recorded to Rerun.",
        epilog="Run `swim-flow <command> --help` for the options of each command.")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of user errors too (or set SWIM_FLOW_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("validate", help="check dataflow files without running them (exit 2 on problems)",
                       description="Report every problem of each file with file:line and key path; exit 2 if any.")
    p.add_argument("files", nargs="+", metavar="FILE")
    _add_set(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", help="run a dataflow",
                       description="Spawn one process per node, wait until all are ready, forward their logs, "
                                   "record every message, and stop on Ctrl-C, --stop-after, a failing node, or "
                                   "when the nodes marked finishes_run are done.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--stop-after", type=float, metavar="SECONDS", help="stop the run after this many seconds")
    p.add_argument("--record", metavar="PATH", help="recording file (default recordings/<name>-<timestamp>.rrd)")
    p.add_argument("--no-record", action="store_true", help="do not record this run")
    p.add_argument("--quiet", "-q", action="store_true", help="no live status, only node logs and errors")
    p.add_argument("--nodes", metavar="ID,ID", help="run only these nodes here (the rest run on other hosts)")
    p.add_argument("--run-id", help="run id shared by all hosts of a multi-host run (default: generated)")
    p.add_argument("--summary", metavar="PATH", help="write a JSON summary (per-node counts, recording counts)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="extra Zenoh endpoint the launcher listens on (e.g. tcp/0.0.0.0:7447); repeatable")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint all processes connect to (router or another host); repeatable")
    p.add_argument("--node-listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint each node listens on instead of the dataflow's zenoh.node_listen "
                        "(tcp/0.0.0.0:0 for nodes other hosts must reach); repeatable")
    _add_set(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("nodes", help="list built-in nodes with their parameters and ports",
                       description="Describe nodes from their declarations, without running them.")
    p.add_argument("names", nargs="*", help="node names, modules or .py files (default: all built-in nodes)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_nodes)

    p = sub.add_parser("graph", help="draw a dataflow as Mermaid or DOT",
                       description="Print a Mermaid flowchart (default) or Graphviz DOT of the dataflow.")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--format", choices=("mermaid", "dot"), default="mermaid")
    p.add_argument("--output", "-o", metavar="PATH")
    _add_set(p)
    p.set_defaults(func=cmd_graph)

    p = sub.add_parser("schema", help="print the JSON Schema of the dataflow format (for editors)",
                       description="Print or write the JSON Schema of dataflow YAML files.")
    p.add_argument("--output", "-o", metavar="PATH")
    p.set_defaults(func=cmd_schema)

    from . import viewer

    viewer.register(sub)  # swim-flow view FILE.rrd ...: the web viewer on 127.0.0.1

    failures = _load_plugins(sub)
    return parser, failures


def _load_plugins(sub) -> list[tuple[str, str]]:
    """Register plugin command groups; a broken plugin becomes a command that reports its error."""
    failures: list[tuple[str, str]] = []
    try:
        eps = metadata.entry_points(group="swim_flow.commands")
    except Exception:  # pragma: no cover - broken metadata
        return failures
    for ep in eps:
        try:
            register = ep.load()
            register(sub)
        except Exception as exc:  # any import-time failure of a plugin
            msg = f"{type(exc).__name__}: {exc}"
            failures.append((ep.name, msg))
            if ep.name in sub.choices:
                continue
            p = sub.add_parser(ep.name, help=f"(unavailable: plugin {ep.value} failed to load)", add_help=False)
            p.add_argument("rest", nargs=argparse.REMAINDER)
            p.set_defaults(func=lambda a, _n=ep.name, _v=ep.value, _m=msg: _broken(_n, _v, _m))
    return failures


def _broken(name: str, value: str, msg: str) -> int:
    print(f"swim-flow {name}: the plugin {value} could not be loaded: {msg}", file=sys.stderr)
    return 1


def command_prog(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """``swim-flow world render``: the prog of the (sub)command that ``args`` selected."""
    while True:
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        chosen = getattr(args, sub.dest, None) if sub is not None else None
        if chosen not in getattr(sub, "choices", {}):
            return parser.prog
        parser = sub.choices[chosen]


def run_command(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """Run the parsed command. The one place where a user error becomes one line and exit 2."""
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        if not errors.is_user_error(exc):
            raise  # a bug: the traceback is what a report needs
        if getattr(args, "debug", False) or os.environ.get("SWIM_FLOW_DEBUG", "") not in ("", "0"):
            traceback.print_exc()
        print(errors.error_line(command_prog(parser, args), exc), file=sys.stderr)
        return errors.EXIT_USER_ERROR


def main(argv: list[str] | None = None) -> int:
    try:
        parser, _ = build_parser()  # plugin imports can take a while: Ctrl-C here exits cleanly too
        args = parser.parse_args(argv)
        return run_command(parser, args)
    except KeyboardInterrupt:  # Ctrl-C outside a run's own handling (loading, validating)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
