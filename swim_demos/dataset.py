"""``DemoDataset``: the training-sample contract the policy codes against.

A map-style dataset (``len`` / ``[i]``, usable directly by ``torch.utils.data.DataLoader``; it
holds no open file handles, so forked workers are safe). Sample ``i`` is one 10 Hz step of one
episode:

    image        uint8   (256, 256, 3)  RGB frame observed before the step's command
    instruction  str
    tendons      float32 (2,)           tendon lengths at that frame
    prev_tendons float32 (2,)           tendon lengths one step earlier (= tendons at step 0)
    step         int                    commands executed before that frame (the episode clock)
    prev_command float32 (2,)           the command executed just before that frame (zeros at step 0)
    anchors      float32 (4, 2)         body anchors in normalised image coords of that frame
    actions      float32 (H, 2)         commands t .. t+H-1; past the episode end the last
                                        command is repeated
    action_mask  bool    (H,)           False where ``actions`` is padding
    target_uv    float32 (2,)           the named target's centre (top face) in normalised image
                                        coords of the nominal camera; NaN when the task names none
    target_mark  float32 (2,)           the target's corner nearest the robot's base (top
                                        face, same coords): where it points, i.e. its yaw up to its
                                        symmetry; NaN for a cylinder (no corner) or no target
    task         str

Numeric arrays of all episodes are loaded once at construction (a few MB for the full dataset);
frames are decoded from PNG on access (~0.7 ms).
"""

from __future__ import annotations

import bisect
from pathlib import Path
from typing import Any

import numpy as np

from swim_demos import format as fmt
from swim_demos.stats import load_stats

DEFAULT_HORIZON = 15


def steps_from_starts(starts: Any, first_steps: Any = None) -> np.ndarray:
    """Flat sample index -> its step within its episode, from the episodes' start offsets
    ``[0, n0, n0 + n1, ...]``; ``first_steps``: each episode's ``start_step`` (default 0)."""
    s = np.asarray(starts)
    steps = np.arange(s[-1]) - np.repeat(s[:-1], s[1:] - s[:-1])
    if first_steps is not None:
        steps = steps + np.repeat(np.asarray(first_steps, int), s[1:] - s[:-1])
    return steps


def tasks_from_starts(tasks: list[str], starts: Any) -> np.ndarray:
    """Flat sample index -> its episode's task, from the episodes' tasks and start offsets."""
    s = np.asarray(starts)
    return np.repeat(np.asarray(tasks, dtype=object), s[1:] - s[:-1])


def _start_step(path: Path, lineno: int, e: dict[str, Any]) -> int:
    """An episode's ``start_step`` (0 unless it continues a policy's rollout), checked."""
    v = e.get("start_step", 0)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise fmt.DatasetFormatError(path, f"episode {lineno}: start_step must be an integer >= 0, got {v!r}")
    return v


def _before_start(path: Path, lineno: int, e: dict[str, Any], first_tendons: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(last command sent, tendon lengths one step) before the episode's first sample: nothing
    sent and the first observation itself for an episode from reset; recorded for corrections."""
    if not e.get("start_step", 0):
        return np.zeros(2, np.float32), np.asarray(first_tendons, np.float32)
    out = []
    for key in ("start_command", "start_prev_tendons"):
        v = np.asarray(e.get(key, []), dtype=np.float64)
        if v.shape != (2,) or not np.all(np.isfinite(v)):
            raise fmt.DatasetFormatError(path, f"episode {lineno}: starts at step {e['start_step']} and needs "
                                         f"{key} as 2 finite numbers, got {e.get(key)!r}")
        out.append(v.astype(np.float32))
    return out[0], out[1]


def target_mark_xy(spec: Any) -> np.ndarray | None:
    """The named target's footprint vertex nearest the robot's base, table (x, y); None for a
    cylinder or no target. With the centre it fixes the target's yaw up to the shape's symmetry (a
    box's 180 deg, a star's 72, a hexagon's 60): the pose a wrap depends on and the centre lacks."""
    from spirob.scene import Shape

    tgt = spec.target
    if tgt is None or Shape(tgt.shape) is Shape.CYLINDER:
        return None
    pts = tgt.footprint()  # a star's notches lie at 0.45 of its radius: from the base, a tip is always nearer
    base = np.array([spec.robot.base_x, spec.robot.base_y])
    return pts[np.argmin(np.hypot(*(pts - base).T))]


def _target_points(episodes: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Per episode, where its named target's centre and its mark (``target_mark_xy``) sit in the
    nominal camera's image; NaN where the task names none, the target has no mark, or the episode
    carries no scene spec."""
    from spirob.env import SpiRobEnv
    from spirob.scene import SceneSpec

    uvs = np.full((len(episodes), 2), np.nan, dtype=np.float32)
    marks = np.full((len(episodes), 2), np.nan, dtype=np.float32)
    env = None
    for i, e in enumerate(episodes):
        if "spec" not in e:
            continue
        spec = SceneSpec.from_dict(e["spec"])
        tgt = spec.target
        if tgt is None:
            continue
        if env is None:  # one camera for all: the projection does not depend on the objects
            env = SpiRobEnv(render=False)
            env.reset(spec)
        uvs[i] = env.project(np.array([[tgt.x, tgt.y]]), z=tgt.height)[0]
        mark = target_mark_xy(spec)
        if mark is not None:
            marks[i] = env.project(mark[None], z=tgt.height)[0]
    if env is not None:
        env.close()
    return uvs, marks


class DemoDataset:
    """Aligned (image, instruction, tendons, anchors, H-step command chunk) samples."""

    def __init__(self, root: str | Path, horizon: int = DEFAULT_HORIZON,
                 tasks: list[str] | None = None):
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        self.root = Path(root)
        self.horizon = horizon
        self.manifest = fmt.check_manifest(self.root)
        index_path = self.root / fmt.EPISODES
        episodes = [e for _, e in fmt.iter_jsonl(index_path)]
        index_bytes = index_path.read_bytes()
        self.stats = self._normalisation_stats(load_stats(self.root))
        if tasks is not None:
            episodes = [e for e in episodes if e.get("task") in set(tasks)]
        if not episodes:
            raise fmt.DatasetFormatError(index_path, "lists no episodes"
                                         + (f" of tasks {tasks}" if tasks else ""))
        self.episodes: list[dict[str, Any]] = episodes
        self.fingerprint: str = fmt.fingerprint_of(index_bytes)
        self._commands: list[np.ndarray] = []
        self._tendons: list[np.ndarray] = []
        self._anchors: list[np.ndarray] = []
        self._start_steps: list[int] = []  # step of the episode's first sample (corrections: > 0)
        self._before: list[tuple[np.ndarray, np.ndarray]] = []  # (command, tendons) before it
        starts = [0]
        for lineno, e in enumerate(episodes, 1):
            for key in ("path", "length", "instruction", "task"):
                if key not in e:
                    raise fmt.DatasetFormatError(index_path, f"episode {lineno} lacks {key!r}")
            ep_dir = self.root / e["path"]
            n = int(e["length"])
            self._commands.append(fmt.load_array(ep_dir / "commands.npy", "commands", n))
            self._tendons.append(fmt.load_array(ep_dir / "tendons.npy", "tendons", n))
            self._anchors.append(fmt.load_array(ep_dir / "anchors.npy", "anchors", n))
            self._start_steps.append(_start_step(index_path, lineno, e))
            self._before.append(_before_start(index_path, lineno, e, self._tendons[-1][0]))
            frames = ep_dir / fmt.FRAMES
            if not frames.is_dir():
                raise fmt.DatasetFormatError(frames, "frames directory is missing")
            missing = [fmt.frame_name(t) for t in (0, n - 1) if not (frames / fmt.frame_name(t)).exists()]
            if missing:
                raise fmt.DatasetFormatError(frames / missing[0], "frame file is missing (truncated episode)")
            starts.append(starts[-1] + n)
        self._starts = starts
        self._targets, self._marks = _target_points(episodes)

    @staticmethod
    def _normalisation_stats(stats: dict[str, Any]) -> dict[str, dict[str, list[float]]]:
        return {g: {k: list(map(float, stats[g][k])) for k in ("q01", "q99", "min", "max", "mean", "std")}
                for g in ("commands", "tendons")}

    def __len__(self) -> int:
        return self._starts[-1]

    def sample_steps(self) -> np.ndarray:
        """Per flat sample index, its step within its episode (a correction episode's first
        sample is at its ``start_step``)."""
        return steps_from_starts(self._starts, self._start_steps)

    def sample_tasks(self) -> np.ndarray:
        """Per flat sample index, its episode's task."""
        return tasks_from_starts([e["task"] for e in self.episodes], self._starts)

    def locate(self, index: int) -> tuple[int, int]:
        """(episode number, step) of a flat sample index."""
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"sample index {index} out of range for {len(self)} samples")
        ep = bisect.bisect_right(self._starts, index) - 1
        return ep, index - self._starts[ep]

    def action_chunk(self, ep: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        cmds = self._commands[ep]
        idx = np.arange(t, t + self.horizon)
        mask = idx < len(cmds)
        return cmds[np.minimum(idx, len(cmds) - 1)].copy(), mask

    def frame(self, ep: int, t: int) -> np.ndarray:
        return fmt.decode_png(self.root / self.episodes[ep]["path"] / fmt.FRAMES / fmt.frame_name(t))

    def __getitem__(self, index: int) -> dict[str, Any]:
        ep, t = self.locate(int(index))
        actions, mask = self.action_chunk(ep, t)
        e = self.episodes[ep]
        before_command, before_tendons = self._before[ep]
        return {
            "image": self.frame(ep, t),
            "instruction": e["instruction"],
            "tendons": self._tendons[ep][t].copy(),
            # one step before; at rest before an episode's first step (a correction: recorded)
            "prev_tendons": self._tendons[ep][t - 1].copy() if t else before_tendons.copy(),
            "step": self._start_steps[ep] + t,  # commands executed before this frame (the episode clock)
            "prev_command": self._commands[ep][t - 1].copy() if t else before_command.copy(),
            "anchors": self._anchors[ep][t].copy(),
            "actions": actions,
            "action_mask": mask,
            "target_uv": self._targets[ep].copy(),
            "target_mark": self._marks[ep].copy(),
            "task": e["task"],
        }

    def tendon_series(self) -> list[np.ndarray]:
        """Every episode's tendon lengths, (T, 2) each (the tendon-change normaliser reads them)."""
        return list(self._tendons)

    def episode_arrays(self, ep: int) -> dict[str, np.ndarray]:
        """All arrays of one episode (for plots and checks), backbone included."""
        d = self.root / self.episodes[ep]["path"]
        n = int(self.episodes[ep]["length"])
        return {
            "commands": self._commands[ep], "tendons": self._tendons[ep], "anchors": self._anchors[ep],
            "backbone": fmt.load_array(d / "backbone.npy", "backbone", n),
        }

    def __repr__(self) -> str:
        return (f"DemoDataset({str(self.root)!r}, episodes={len(self.episodes)}, samples={len(self)}, "
                f"horizon={self.horizon}, fingerprint={self.fingerprint})")
