"""A hand-run script's ``--help`` opens with its docstring's first paragraph, whole.

Why: the scripts and benchmarks build their argparse description from ``__doc__``; taking its first
*line* cut every description mid-sentence. Checked statically (no imports of torch or MuJoCo):
each ``ArgumentParser(description=...)`` expression that cuts ``__doc__`` is evaluated on the
module's docstring.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted([*ROOT.glob("scripts/*.py"), *ROOT.glob("benchmarks/*.py")])


def _descriptions(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    doc = ast.get_docstring(tree, clean=False) or ""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "ArgumentParser":
            for kw in node.keywords:
                if kw.arg == "description" and not isinstance(kw.value, ast.Name):  # a whole __doc__ is whole
                    expr = compile(ast.Expression(kw.value), str(path), "eval")
                    out.append(eval(expr, {"__doc__": doc}))  # noqa: S307 - our own source, names only __doc__
    return out


def test_the_check_sees_the_scripts():
    assert sum(len(_descriptions(p)) for p in FILES) >= 10


@pytest.mark.parametrize("path", FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_description_is_whole_sentences(path: Path):
    for text in _descriptions(path):
        words = " ".join(text.split())
        assert words, f"{path.name}: empty --help description"
        assert words[-1] in ".?)", f"{path.name}: --help description is cut mid-sentence: ...{words[-60:]!r}"
