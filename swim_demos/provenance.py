"""What produced a dataset's bytes besides our code: the simulator, renderer and encoder versions.

A regenerated dataset can differ from an earlier one only in its frames (another Mesa or MuJoCo
renders a slightly different picture) while every command, tendon length and episode length is the
same; the fingerprint then changes. Each generation run records these versions in the manifest so
that such a difference can be traced, and a resumed run on other software is warned about.
"""

from __future__ import annotations

import os
import platform
from typing import Any


def software_versions() -> dict[str, str]:
    """Versions of what simulates, renders and encodes the demonstrations on this machine."""
    import cv2
    import mujoco
    import numpy as np

    return {"python": platform.python_version(), "numpy": np.__version__, "mujoco": mujoco.__version__,
            "opencv": cv2.__version__, "mujoco_gl": os.environ.get("MUJOCO_GL", ""),
            "machine": platform.machine()}


def differences(before: dict[str, Any], now: dict[str, Any]) -> list[str]:
    """``"mujoco 3.3.7 -> 4.1.0"`` for each key whose value changed (keys missing on one side too)."""
    return [f"{k} {before.get(k, '?')} -> {now.get(k, '?')}" for k in sorted(set(before) | set(now))
            if before.get(k) != now.get(k)]
