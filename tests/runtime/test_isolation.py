"""swim_flow stays generic: importing all of it pulls in no SpiRob/MuJoCo/torch/policy code."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_swim_flow_imports_nothing_domain_specific():
    code = """
import pkgutil, importlib, sys, swim_flow
mods = ['swim_flow.' + m.name for m in pkgutil.iter_modules(swim_flow.__path__)]
for m in mods:
    importlib.import_module(m)
import swim_flow.cli as cli
cli.build_parser.__name__  # the CLI module itself, without loading plugins
bad = sorted(k for k in sys.modules if k.split('.')[0] in {'spirob', 'swim_demos', 'swim_vla', 'mujoco', 'torch'})
print(len(mods), bad)
assert len(mods) >= 10, mods
assert not bad, bad
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_builtin_node_modules_are_cheap_to_import():
    code = """
import sys, swim_flow.registry as r
for n in r.builtin_names():
    r.load_spec(r.resolve(n))
heavy = sorted(k for k in sys.modules if k.split('.')[0] in {'zenoh', 'rerun', 'torch', 'mujoco', 'cv2'})
assert not heavy, heavy
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
