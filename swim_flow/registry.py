"""Resolve the ``node:`` of a dataflow entry to a module with ``SPEC`` and ``run``.

Three forms: a built-in name (``frame_source`` -> ``nodes.frame_source``), a dotted module
path (``mypkg.my_node``) or a path to a ``.py`` file (relative to the dataflow file).
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from .spec import NodeSpec

BUILTIN_PACKAGE = "nodes"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


class NodeResolveError(LookupError):
    """The node could not be found or does not follow the node-module contract."""


@dataclass(frozen=True)
class NodeRef:
    """Where a node's code lives: ``module`` (importable name) or ``file`` (a .py path)."""

    module: str | None = None
    file: str | None = None

    def label(self) -> str:
        return self.module or str(self.file)


def resolve(node: str, base_dir: Path | None = None) -> NodeRef:
    """Map the YAML ``node:`` string to a :class:`NodeRef` (does not import it)."""
    if node.endswith(".py") or "/" in node:
        p = Path(node)
        if not p.is_absolute() and base_dir is not None:
            p = (base_dir / p)
        if not p.is_file():
            raise NodeResolveError(f"node file {node!r} not found (looked at {p})")
        return NodeRef(file=str(p.resolve()))
    if not _NAME.match(node):
        raise NodeResolveError(f"{node!r} is neither a built-in node name, a module path nor a .py file")
    if "." not in node:
        return NodeRef(module=f"{BUILTIN_PACKAGE}.{node}")
    return NodeRef(module=node)


def load_module(ref: NodeRef) -> ModuleType:
    """Import the node module; errors are wrapped so callers can report them per node."""
    try:
        if ref.file:
            name = "swim_flow_node_" + re.sub(r"\W", "_", Path(ref.file).stem)
            spec = importlib.util.spec_from_file_location(name, ref.file)
            if spec is None or spec.loader is None:
                raise NodeResolveError(f"cannot load {ref.file}")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[name] = mod
            spec.loader.exec_module(mod)
            return mod
        assert ref.module
        return importlib.import_module(ref.module)
    except ModuleNotFoundError as exc:
        if ref.module and exc.name and ref.module.startswith(exc.name):
            short = ref.module.removeprefix(BUILTIN_PACKAGE + ".")
            known = ", ".join(builtin_names())
            raise NodeResolveError(f"unknown node type {short!r} (built-in nodes: {known})") from exc
        raise NodeResolveError(f"importing {ref.label()} failed: {exc}") from exc
    except NodeResolveError:
        raise
    except Exception as exc:
        raise NodeResolveError(f"importing {ref.label()} failed: {type(exc).__name__}: {exc}") from exc


def load_spec(ref: NodeRef) -> tuple[NodeSpec, ModuleType]:
    """Import the module and return its ``SPEC`` after checking the contract."""
    mod = load_module(ref)
    spec = getattr(mod, "SPEC", None)
    if not isinstance(spec, NodeSpec):
        raise NodeResolveError(f"{ref.label()} has no `SPEC = NodeSpec(...)`")
    if not callable(getattr(mod, "run", None)):
        raise NodeResolveError(f"{ref.label()} has no `run(node, params)` function")
    return spec, mod


def builtin_names() -> list[str]:
    """Names of the modules in the built-in ``nodes`` package."""
    try:
        pkg = importlib.import_module(BUILTIN_PACKAGE)
    except ImportError:
        return []
    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_"))
