"""The deployment side never reads the twin's internals: no imports, no config paths, no wiring.

Like tests/runtime/test_isolation.py for the runtime: the camera, segmenter, virtual world,
policy and CAN motor nodes, and every library they run on, must work unchanged on a real rig, so
none of them may import ``swim_twin``, name its config files, or take an input from the twin node
(whose only outputs are for the recording: its referee verdict and ground truth).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DEPLOYMENT_PACKAGES = ("swim_flow", "swim_hardware", "swim_deploy", "swim_vla", "spirob", "swim_demos")
TWIN_NODES = {"twin.py", "__init__.py"}
FORBIDDEN_TEXT = ("swim_twin", "configs/twin")


def deployment_sources() -> list[Path]:
    files = [p for pkg in DEPLOYMENT_PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    files += [p for p in (ROOT / "nodes").glob("*.py") if p.name not in TWIN_NODES]
    return sorted(files)


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    mods: set[str] = set()
    for node in ast.walk(tree):  # imports inside functions count too (nodes import inside run)
        if isinstance(node, ast.Import):
            mods |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mods.add(node.module)
    return mods


def test_there_is_a_deployment_side_to_check():
    names = {p.name for p in deployment_sources()}
    assert {"can_motor.py", "camera.py"} <= names, sorted(names)


@pytest.mark.parametrize("path", deployment_sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_deployment_module_imports_or_names_the_twin(path: Path):
    bad = sorted(m for m in imported_modules(path) if m.split(".")[0] == "swim_twin")
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
    text = path.read_text()
    for word in FORBIDDEN_TEXT:
        assert word not in text, f"{path.relative_to(ROOT)} mentions {word!r}"


def _flows() -> list[Path]:
    return sorted((ROOT / "dataflows").rglob("*.yaml"))


@pytest.mark.parametrize("flow", _flows(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_deployment_node_takes_an_input_from_the_twin(flow: Path):
    data = yaml.safe_load(flow.read_text())
    twins = {n["id"] for n in data["nodes"] if n.get("node") == "twin"}
    if "hardware" in flow.parts:
        assert not twins, f"{flow}: a hardware dataflow must not run the twin"
    for n in data["nodes"]:
        for port, src in (n.get("inputs") or {}).items():
            src = src["source"] if isinstance(src, dict) else src
            assert src.split("/")[0] not in twins, f"{flow}: {n['id']}.{port} reads the twin's {src}"
