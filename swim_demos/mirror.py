"""Mirrored demonstrations: the robot's left/right symmetry as a second, exact set of demos.

SpiRob, its two tendons, the table and the top-down camera are symmetric about the robot's axis
(table y = 0, the image's vertical centre line). A demonstration mirrored about that axis — image
flipped left-right, the two tendon columns and the two command columns swapped, anchors and the
target mirrored (u -> 1 - u), objects at (x, -y) with yaw -> -yaw, reset joints negated, "left" and
"right" swapped in the instruction — is a demonstration of the mirrored condition. This is checked
by replay in ``tests/demos/test_mirror.py`` (the mirrored command sequence, played in the mirrored
scene, reproduces the flipped frames and swapped tendon lengths; measured: identical tendons, mean
pixel difference 0.003 of 255).

A mirrored condition may land in a cell that the split hash assigns to the *test* split; such
episodes are never mirrored, or the held-out claim would break (``MirroredDemos.dropped``).
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from spirob.sampling import condition_key, split_of_cell
from spirob.scene import SceneSpec

_SIDE = re.compile(r"\b(left|right)(wards?)?\b", re.IGNORECASE)


def mirror_instruction(text: str) -> str:
    """Swap the words "left"/"right" (and "leftward(s)"/"rightward(s)"), keeping their case."""

    def swap(m: re.Match) -> str:
        word = m.group(1)
        new = "right" if word.lower() == "left" else "left"
        if word.isupper():
            new = new.upper()
        elif word[0].isupper():
            new = new.capitalize()
        return new + (m.group(2) or "")

    return _SIDE.sub(swap, text)


def mirror_spec(spec: SceneSpec) -> SceneSpec:
    """The condition mirrored about the robot's axis (table y = 0); raises if the base is off-axis."""
    d = spec.to_dict()
    robot = d["robot"]
    if abs(float(robot.get("base_y", 0.0))) > 1e-9 or abs(float(robot.get("base_yaw", 0.0))) > 1e-9:
        raise ValueError(f"{spec.condition_id or 'spec'}: a base off the camera's axis has no mirror image in this camera")
    robot["reset_joints"] = [-float(q) for q in robot.get("reset_joints", [])]
    for o in d["objects"]:
        o["y"], o["yaw"] = -float(o["y"]), -float(o["yaw"])
    if d.get("direction"):
        d["direction"] = {"left": "right", "right": "left"}[d["direction"]]
    d["instruction"] = mirror_instruction(d["instruction"])
    if d.get("condition_id"):
        d["condition_id"] = d["condition_id"] + ".mirror"
    return SceneSpec.from_dict(d)


def mirror_sample(item: dict[str, Any]) -> dict[str, Any]:
    """One training sample (``DemoDataset`` contract) mirrored; arrays are new, the input is untouched."""
    out = dict(item)
    out["image"] = np.ascontiguousarray(item["image"][:, ::-1])
    out["tendons"] = item["tendons"][::-1].copy()
    if "prev_tendons" in item:
        out["prev_tendons"] = item["prev_tendons"][::-1].copy()
    if "prev_command" in item:
        out["prev_command"] = item["prev_command"][::-1].copy()
    out["actions"] = item["actions"][:, ::-1].copy()
    anchors = item["anchors"].copy()
    anchors[:, 0] = 1.0 - anchors[:, 0]
    out["anchors"] = anchors
    for key in ("target_uv", "target_mark"):  # the base is on the axis: the nearest corner stays nearest
        if key in item:
            t = item[key].copy()
            t[0] = 1.0 - t[0]
            out[key] = t
    out["instruction"] = mirror_instruction(item["instruction"])
    return out


def _mirror_stats(stats: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, list[float]]]:
    """Normalisation stats of data + its mirror: bounds cover both columns, means average them."""
    out = {}
    for group, s in stats.items():
        low = {k: [min(s[k]), min(s[k])] if len(s[k]) == 2 else s[k] for k in ("q01", "min")}
        high = {k: [max(s[k]), max(s[k])] if len(s[k]) == 2 else s[k] for k in ("q99", "max")}
        mean = float(np.mean(s["mean"]))
        # pooled std of the two columns (each column's spread plus the spread of their means)
        var = float(np.mean(np.square(s["std"])) + np.var(s["mean"]))
        out[group] = {**low, **high, "mean": [mean] * len(s["mean"]), "std": [var ** 0.5] * len(s["std"])}
    return out


class MirroredDemos:
    """A ``DemoDataset`` plus the mirror image of every episode whose mirror stays in the train split.

    Same sample contract; ``len`` = base samples + mirrored samples; ``fingerprint`` extends the
    base's, so a run trained with and without mirroring cannot be resumed across.
    """

    def __init__(self, base: Any) -> None:
        self.base = base
        self.kept: list[int] = []
        self.dropped: list[str] = []
        for ep, e in enumerate(base.episodes):
            if "spec" not in e:
                raise ValueError(f"episode {e.get('episode_id', ep)} carries no scene spec: it cannot be mirrored "
                                 "(regenerate the dataset with `swim-flow demos generate`)")
            spec = mirror_spec(SceneSpec.from_dict(e["spec"]))
            if split_of_cell(spec.task, condition_key(spec)) == "train":
                self.kept.append(ep)
            else:
                self.dropped.append(e.get("episode_id", str(ep)))
        lengths = [int(base.episodes[ep]["length"]) for ep in self.kept]
        self._starts = np.concatenate([[0], np.cumsum(lengths)]).astype(int)
        self.stats = _mirror_stats(base.stats)
        self.fingerprint = f"{base.fingerprint}+mirror"
        self.horizon = base.horizon

    def __len__(self) -> int:
        return len(self.base) + int(self._starts[-1])

    def tendon_series(self) -> list[np.ndarray]:
        """The base episodes' and the kept mirrors' tendon lengths (columns swapped)."""
        base = self.base.tendon_series()
        return base + [base[ep][:, ::-1] for ep in self.kept]

    def sample_steps(self) -> np.ndarray:
        """Per flat sample index (originals first, then mirrors), its step within its episode."""
        from swim_demos.dataset import steps_from_starts

        first = [int(self.base.episodes[ep].get("start_step", 0)) for ep in self.kept]
        return np.concatenate([self.base.sample_steps(), steps_from_starts(self._starts, first)])

    def sample_tasks(self) -> np.ndarray:
        """Per flat sample index (originals first, then mirrors), its episode's task."""
        from swim_demos.dataset import tasks_from_starts

        mirrored = tasks_from_starts([self.base.episodes[ep]["task"] for ep in self.kept], self._starts)
        return np.concatenate([self.base.sample_tasks(), mirrored])

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if index < 0:
            index += len(self)
        if index < len(self.base):
            return self.base[index]
        j = index - len(self.base)
        if not 0 <= j < self._starts[-1]:
            raise IndexError(f"sample index {index} out of range for {len(self)} samples")
        k = int(np.searchsorted(self._starts, j, side="right") - 1)
        ep = self.kept[k]
        return mirror_sample(self.base[self.base._starts[ep] + (j - int(self._starts[k]))])

    def __repr__(self) -> str:
        return (f"MirroredDemos({self.base!r}, mirrored episodes={len(self.kept)}, "
                f"dropped (mirror in a test cell)={len(self.dropped)}, samples={len(self)})")
