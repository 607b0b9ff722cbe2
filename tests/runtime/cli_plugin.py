"""A `swim_flow.commands` plugin for tests/runtime/test_cli_errors.py: one command per outcome."""

from __future__ import annotations

from swim_flow.errors import UserError


def register(subparsers) -> None:
    p = subparsers.add_parser("probe", help="test command")
    sub = p.add_subparsers(dest="probe_command", required=True)
    for name, func in (("user", _user), ("path", _path), ("bug", _bug)):
        sub.add_parser(name).set_defaults(func=func)


def _user(args) -> int:
    raise UserError("the input is wrong in a way the user can fix")


def _path(args) -> int:
    open("/nonexistent/swim-flow-probe.yaml")
    return 0


def _bug(args) -> int:
    return {}["a bug"]
