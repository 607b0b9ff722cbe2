"""Reading user files: UTF-8 text only, YAML without alias bombs, every failure in one line.

For any file a user hands to a command (dataflows, configs, scene specs, calibration, a
checkpoint's JSON)::

    from swim_flow import safe_yaml

    data = safe_yaml.load(path)                  # a YAML file -> plain Python (yaml.SafeLoader types)
    data = safe_yaml.loads(text, name="--set x")  # the same for a string
    node = safe_yaml.compose(text, name)          # the checked yaml.Node graph (for line numbers)
    obj = safe_yaml.load_json(path)               # a JSON file, same text checks
    text = safe_yaml.read_text(path)              # UTF-8 text (a leading BOM is allowed)

Each raises :class:`UserFileError` (a :class:`~swim_flow.errors.UserError`) whose message starts
with the file name (and line when known): not readable, larger than ``max_bytes``, not UTF-8
(with the byte offset), invalid YAML/JSON, nested deeper than ``max_depth``, or a document that
expands through its aliases (``&a`` / ``*a``) to more than ``max_nodes`` nodes, which is how a
few hundred bytes ("billion laughs") would otherwise take minutes and gigabytes downstream. The
limits are keyword arguments with the module defaults below.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml

from .errors import UserError

#: Largest file read (bytes).
MAX_BYTES = 16 * 1024 * 1024
#: Most nodes (scalars, sequences, mappings) a YAML document may have with its aliases expanded.
MAX_NODES = 100_000
#: Deepest nesting of sequences/mappings.
MAX_DEPTH = 100


class UserFileError(UserError, ValueError):
    """A user file that cannot be used; ``file``, ``line`` (1-based or None) and ``detail``."""

    def __init__(self, file: str, detail: str, line: int | None = None) -> None:
        self.file, self.detail, self.line = str(file), detail, line
        super().__init__(f"{self.file}{f':{line}' if line else ''}: {detail}")


def read_text(path: str | Path, *, max_bytes: int = MAX_BYTES) -> str:
    """The file as text; refuses what cannot be read, is too large or is not UTF-8."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise UserFileError(path, f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise UserFileError(path, f"larger than {max_bytes // (1024 * 1024)} MiB (the limit for a text file here)")
    return decode(data, str(path))


def decode(data: bytes, name: str) -> str:
    """UTF-8 bytes -> text, or UserFileError naming the first bad byte and its offset."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise UserFileError(name, f"not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start} "
                                  f"(is it the right file? binary files cannot be read)", line) from None


def compose(text: str, name: str = "<string>", *, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH) -> Any:
    """Parse one YAML document to its node graph (None when empty) and check its expanded size."""
    try:
        loader = _loader(text, name)
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, name, text) from None
    try:
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, name, text) from None
    except RecursionError:
        raise UserFileError(name, f"nested too deeply (the limit is {max_depth} levels)") from None
    finally:
        loader.dispose()
    if node is not None:
        check_expansion(node, name, max_nodes=max_nodes, max_depth=max_depth)
    return node


def loads(text: str, name: str = "<string>", *, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH) -> Any:
    """One YAML document -> Python objects (SafeLoader: no tags that run code), checked first."""
    try:
        loader = _loader(text, name)
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, name, text) from None
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        check_expansion(node, name, max_nodes=max_nodes, max_depth=max_depth)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, name, text) from None
    except RecursionError:
        raise UserFileError(name, f"nested too deeply (the limit is {max_depth} levels)") from None
    finally:
        loader.dispose()


def load(path: str | Path, **limits: int) -> Any:
    """A YAML file -> Python objects; see :func:`loads` and :func:`read_text` for the checks."""
    size = {k: v for k, v in limits.items() if k == "max_bytes"}
    shape = {k: v for k, v in limits.items() if k != "max_bytes"}
    return loads(read_text(path, **size), str(path), **shape)


def load_json(path: str | Path, *, max_bytes: int = MAX_BYTES) -> Any:
    """A JSON file -> Python objects, with the same text checks as YAML files."""
    text = read_text(path, max_bytes=max_bytes).removeprefix("\ufeff")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserFileError(path, f"invalid JSON: {exc.msg} (column {exc.colno})", exc.lineno) from None
    except RecursionError:
        raise UserFileError(path, "invalid JSON: nested too deeply") from None


def check_expansion(node: Any, name: str, *, max_nodes: int = MAX_NODES, max_depth: int = MAX_DEPTH) -> int:
    """Count the nodes of ``node`` with every alias expanded (each shared node once per use),
    without expanding anything; refuse recursive aliases, more than ``max_nodes`` or deeper than
    ``max_depth``. Returns the count."""
    size: dict[int, int] = {}  # id(node) -> expanded size (capped at max_nodes + 1)
    open_: set[int] = set()  # nodes on the current path (a child among them = a recursive alias)
    stack: list[tuple[Any, int, bool]] = [(node, 1, False)]
    while stack:
        n, depth, done = stack.pop()
        if done:
            open_.discard(id(n))
            size[id(n)] = min(max_nodes + 1, 1 + sum(size[id(c)] for c in _children(n)))
            continue
        if id(n) in size:
            continue
        if id(n) in open_:
            raise UserFileError(name, "an alias refers to a node that contains it (recursive alias)",
                                n.start_mark.line + 1)
        if depth > max_depth:
            raise UserFileError(name, f"nested too deeply (the limit is {max_depth} levels)", n.start_mark.line + 1)
        open_.add(id(n))
        stack.append((n, depth, True))
        stack.extend((c, depth + 1, False) for c in _children(n))
    total = size[id(node)]
    if total > max_nodes:
        how = "has" if len(size) > max_nodes else "expands through its aliases (&anchor / *alias) to"
        raise UserFileError(name, f"the document {how} more than {max_nodes} nodes; refused (the limit "
                                  f"is {max_nodes} nodes)")
    return total


def _loader(text: str, name: str) -> yaml.SafeLoader:
    loader = yaml.SafeLoader(text)
    loader.name = name  # PyYAML's marks ("in <name>, line N") then name the file
    return loader


def _children(n: Any) -> list[Any]:
    if isinstance(n, yaml.MappingNode):
        return [x for kv in n.value for x in kv]
    if isinstance(n, yaml.SequenceNode):
        return list(n.value)
    return []


def _yaml_error(exc: yaml.YAMLError, name: str, text: str) -> UserFileError:
    """One line: PyYAML's own message spans several, with a snippet of the file."""
    if isinstance(exc, yaml.reader.ReaderError):  # a control character: rather a binary file
        line = text.count("\n", 0, exc.position) + 1
        return UserFileError(name, f"not a text file: control character #x{exc.character:04x} at character "
                                   f"{exc.position}", line)
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = getattr(exc, "problem", None)
    if problem is None:
        return UserFileError(name, f"invalid YAML: {' '.join(str(exc).split())}")
    context = getattr(exc, "context", None)
    text = f"{context + ', ' if context else ''}{problem}" + (f" (column {mark.column + 1})" if mark else "")
    return UserFileError(name, f"invalid YAML: {text}", None if mark is None else mark.line + 1)
