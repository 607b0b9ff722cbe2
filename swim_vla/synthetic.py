"""A small synthetic dataset with the DemoDataset contract, for tests, benchmarks and the
text-option experiment while the real demonstrations are being generated.

Each item shows three coloured discs on a grey table; the instruction names one colour (in one of
several phrasings) and the command chunk ramps towards torques set by the named disc's position
and the tendon lengths; the four anchors lie on the segment from the base to the target. So the
action depends on image, text and proprio together.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

COLOURS = {"red": (220, 40, 40), "blue": (40, 70, 220), "green": (40, 180, 60)}
TRAIN_PHRASINGS = ("reach the {c} block", "move to the {c} block", "touch the {c} object", "grasp the {c} disc")
HELDOUT_PHRASINGS = ("please go towards the {c} one", "head for the {c} target", "approach that {c} item")


class SyntheticDemoDataset:
    """Map-style dataset: items as in ``swim_demos.dataset.DemoDataset`` (see docs/policy.md)."""

    def __init__(self, n: int = 64, seed: int = 0, horizon: int = 15, phrasings: tuple[str, ...] = TRAIN_PHRASINGS,
                 pad_fraction: float = 0.25, torque_scale: float = 0.3) -> None:
        rng = np.random.default_rng(seed)
        self.n, self.horizon = n, horizon
        self.phrasings = phrasings
        cols = list(COLOURS)
        self.pos = rng.uniform(0.15, 0.85, size=(n, 3, 2)).astype(np.float32)
        self.target = rng.integers(0, 3, size=n)
        self.phr = rng.integers(0, len(phrasings), size=n)
        self.tendons = rng.uniform(0.20, 0.30, size=(n, 2)).astype(np.float32)
        self.pad = np.where(rng.random(n) < pad_fraction, rng.integers(1, horizon - 1, size=n), 0)
        self.instr = [phrasings[p].format(c=cols[t]) for p, t in zip(self.phr, self.target)]
        ramp = (np.arange(1, horizon + 1, dtype=np.float32) / horizon)[None, :, None]
        tgt = self.pos[np.arange(n), self.target]  # (n, 2)
        goal = torque_scale * (0.2 + 0.8 * tgt) * (1 + 2.0 * (self.tendons - 0.25))
        act = (0.05 + (goal[:, None, :] - 0.05) * ramp).astype(np.float32)
        for i in range(n):  # padding repeats the last real command
            if self.pad[i]:
                act[i, horizon - self.pad[i]:] = act[i, horizon - self.pad[i] - 1]
        self.actions = act
        base = np.array([0.5, 0.95], dtype=np.float32)
        frac = np.array([0.25, 0.5, 0.75, 1.0], dtype=np.float32)[None, :, None]
        self.anchors = (base + frac * (tgt[:, None, :] - base)).astype(np.float32)
        flat_a = act.reshape(-1, 2)
        self.stats = {"commands": _stats(flat_a), "tendons": _stats(self.tendons)}
        self.fingerprint = hashlib.sha256(json.dumps([n, seed, horizon, list(phrasings), pad_fraction, torque_scale]).encode()).hexdigest()[:16]
        self.task = "reaching"

    def __len__(self) -> int:
        return self.n

    def image(self, i: int) -> np.ndarray:
        img = np.full((256, 256, 3), 128, np.uint8)
        yy, xx = np.mgrid[0:256, 0:256]
        for k, rgb in enumerate(COLOURS.values()):
            u, v = self.pos[i, k] * 256
            img[(xx - u) ** 2 + (yy - v) ** 2 < 14 ** 2] = rgb
        return img

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.n:
            raise IndexError(i)
        mask = np.ones(self.horizon, bool)
        if self.pad[i]:
            mask[self.horizon - self.pad[i]:] = False
        return {"image": self.image(i), "instruction": self.instr[i], "tendons": self.tendons[i].copy(),
                "anchors": self.anchors[i].copy(), "actions": self.actions[i].copy(), "action_mask": mask,
                "target_uv": self.pos[i, self.target[i]].copy(), "task": self.task}


def _stats(x: np.ndarray) -> dict[str, list[float]]:
    return {"q01": np.quantile(x, 0.01, axis=0).tolist(), "q99": np.quantile(x, 0.99, axis=0).tolist(),
            "min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(), "std": x.std(0).tolist()}
