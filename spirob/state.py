"""The body state that success checks, plots and experts read: geometry only, no MuJoCo handles.

The environment fills it from the simulator; tests construct it by hand, so every success check can
be exercised on exact, hand-made configurations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class BodyState:
    """Planar body configuration in the table frame (metres).

    backbone:        (L+1, 2) points along the centre line from the base joint to the tip,
                     one per link boundary (L = number of links).
    link_half_widths:(L,) half-width of each link (tapers from base to tip).
    target_contacts: (L,) True where that link currently touches the target object.
    joint_angles:    (J,) hinge angles, rad, positive = bending to the left (+y of base frame).
    """

    backbone: np.ndarray
    link_half_widths: np.ndarray
    target_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    joint_angles: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_links(self) -> int:
        return int(self.backbone.shape[0] - 1)

    @property
    def tip(self) -> np.ndarray:
        return self.backbone[-1]

    def arc_length(self) -> np.ndarray:
        """Cumulative arc length (L+1,) from the base."""
        seg = np.linalg.norm(np.diff(self.backbone, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])
