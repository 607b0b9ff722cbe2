"""How a node module declares itself: parameters (a dataclass), ports and flags.

A node module (``nodes/<name>.py``) exposes ``SPEC = NodeSpec(...)`` and ``run(node, params)``.
``SPEC`` is read by ``swim-flow validate`` / ``swim-flow nodes`` without running the node, so
node modules must stay cheap to import: heavy imports belong inside ``run``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import MISSING, dataclass, field
from typing import Any, Callable

from .messages import MESSAGE_TYPES, type_names


def param(default: Any = MISSING, help: str = "", *, ge: float | None = None, le: float | None = None,
          choices: tuple | None = None, default_factory: Callable[[], Any] | None = None) -> Any:
    """A dataclass field with a description and optional bounds/choices, checked by ``validate``."""
    meta = {"help": help, "ge": ge, "le": le, "choices": choices}
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Port:
    """An input or output port. ``types`` restricts message types (empty = any); ``"timer"`` inputs tick."""

    help: str = ""
    types: tuple[type, ...] = ()
    timer: bool = False
    optional: bool = True

    def describe(self) -> str:
        kind = "timer" if self.timer else type_names(self.types)
        return f"{kind}{'' if self.optional else ', required'}" + (f" - {self.help}" if self.help else "")


@dataclass(frozen=True)
class NodeSpec:
    """Everything the runtime needs to know about a node type before running it."""

    description: str
    params: type | None = None
    inputs: dict[str, Port] = field(default_factory=dict)
    outputs: dict[str, Port] = field(default_factory=dict)
    #: accept input / output port names not declared above (generic nodes such as echo)
    dynamic_inputs: bool = False
    dynamic_outputs: bool = False


class ParamError(ValueError):
    """A parameter failed its declared schema; ``key`` names it."""

    def __init__(self, key: str, msg: str) -> None:
        super().__init__(f"{key}: {msg}")
        self.key, self.msg = key, msg


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def check_value(key: str, tp: Any, value: Any) -> Any:
    """Check (and lightly coerce: int -> float) ``value`` against annotation ``tp``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return check_value(key, a, value)
            except ParamError as exc:
                errors.append(exc.msg)
        raise ParamError(key, f"expected {_type_name(tp)}, got {value!r}")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ParamError(key, f"expected a list, got {type(value).__name__} {value!r}")
        inner = args[0] if args else Any
        return [check_value(f"{key}[{i}]", inner, v) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ParamError(key, f"expected a mapping, got {type(value).__name__}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ParamError(key, f"expected bool, got {type(value).__name__} {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(key, f"expected int, got {type(value).__name__} {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(key, f"expected float, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ParamError(key, f"expected str, got {type(value).__name__} {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ParamError(key, f"expected {tp.__name__}, got {type(value).__name__}")
    return value


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def build_params(cls: type | None, raw: dict[str, Any]) -> tuple[Any, list[ParamError]]:
    """Build the params dataclass from a mapping; returns (instance or None, all errors)."""
    raw = dict(raw or {})
    if cls is None:
        return None, [ParamError(k, "this node takes no parameters") for k in raw]
    errors: list[ParamError] = []
    hints = _hints(cls)
    values: dict[str, Any] = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in raw:
        if k not in fields:
            errors.append(ParamError(k, f"unknown parameter (known: {', '.join(fields) or 'none'})"))
    for name, f in fields.items():
        if name not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                errors.append(ParamError(name, "required parameter is missing"))
            continue
        try:
            v = check_value(name, hints.get(name, Any), raw[name])
            meta = f.metadata or {}
            if meta.get("ge") is not None and isinstance(v, (int, float)) and v < meta["ge"]:
                raise ParamError(name, f"must be >= {meta['ge']}, got {v}")
            if meta.get("le") is not None and isinstance(v, (int, float)) and v > meta["le"]:
                raise ParamError(name, f"must be <= {meta['le']}, got {v}")
            if meta.get("choices") and v not in meta["choices"]:
                raise ParamError(name, f"must be one of {list(meta['choices'])}, got {v!r}")
            values[name] = v
        except ParamError as exc:
            errors.append(exc)
    if errors:
        return None, errors
    return cls(**values), []


def describe_params(cls: type | None) -> list[dict[str, Any]]:
    """Rows (name, type, default, help) for ``swim-flow nodes``."""
    if cls is None:
        return []
    hints = _hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if f.default is not MISSING:
            default: Any = f.default
        elif f.default_factory is not MISSING:
            default = f.default_factory()
        else:
            default = "<required>"
        meta = f.metadata or {}
        extra = []
        if meta.get("ge") is not None:
            extra.append(f">={meta['ge']}")
        if meta.get("le") is not None:
            extra.append(f"<={meta['le']}")
        if meta.get("choices"):
            extra.append("one of " + "/".join(map(str, meta["choices"])))
        rows.append({"name": f.name, "type": _type_name(hints.get(f.name, Any)), "default": default,
                     "help": meta.get("help", ""), "constraints": ", ".join(extra)})
    return rows


def param_type(cls: type | None, name: str) -> Any:
    """The annotation of parameter ``name`` (used to type ``--set`` overrides)."""
    if cls is None:
        return None
    return _hints(cls).get(name)


__all__ = ["NodeSpec", "Port", "param", "ParamError", "build_params", "describe_params", "MESSAGE_TYPES"]
