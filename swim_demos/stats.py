"""Dataset statistics saved as ``stats.json``: what the policy normalises with (q01/q99 bounds
of commands and tendon lengths, as OpenVLA-OFT's BOUNDS_Q99), plus episode lengths and counts
that the report prints."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from swim_demos import format as fmt

STAT_KEYS = ("q01", "q99", "min", "max", "mean", "std")


def array_stats(x: np.ndarray) -> dict[str, list[float]]:
    """Per-dimension statistics of (N, D) samples, as plain lists for JSON."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"need a non-empty (N, D) array, got shape {x.shape}")
    return {
        "q01": np.quantile(x, 0.01, axis=0).tolist(),
        "q99": np.quantile(x, 0.99, axis=0).tolist(),
        "min": x.min(axis=0).tolist(),
        "max": x.max(axis=0).tolist(),
        "mean": x.mean(axis=0).tolist(),
        "std": x.std(axis=0).tolist(),
    }


def compute_stats(episodes: Iterable[dict[str, Any]], commands: list[np.ndarray],
                  tendons: list[np.ndarray]) -> dict[str, Any]:
    """Stats over all steps of all episodes (index entries aligned with the array lists)."""
    episodes = list(episodes)
    if not episodes:
        raise ValueError("no episodes: cannot compute statistics of an empty dataset")
    lengths = np.array([e["length"] for e in episodes], np.float64)
    by_task: dict[str, list[float]] = {}
    for e in episodes:
        by_task.setdefault(e["task"], []).append(e["length"])
    return {
        "format_version": fmt.FORMAT_VERSION,
        "commands": array_stats(np.concatenate(commands)),
        "tendons": array_stats(np.concatenate(tendons)),
        "episode_length": {"min": int(lengths.min()), "max": int(lengths.max()),
                           "mean": float(lengths.mean()), "total_steps": int(lengths.sum()),
                           "per_task_mean": {t: float(np.mean(v)) for t, v in sorted(by_task.items())}},
        "episodes_per_task": dict(sorted(Counter(e["task"] for e in episodes).items())),
        "conditions_per_task": dict(sorted(Counter(  # corrections count as their source condition
            t for t, _ in {(e["task"], e.get("source_condition", e["condition_id"])) for e in episodes}).items())),
        "n_episodes": len(episodes),
    }


def stats_from_disk(root: str | Path) -> dict[str, Any]:
    """Recompute the statistics from the episode arrays listed in ``episodes.jsonl``."""
    root = Path(root)
    entries = [e for _, e in fmt.iter_jsonl(root / fmt.EPISODES)]
    cmds, tens = [], []
    for e in entries:
        ep = root / e["path"]
        cmds.append(fmt.load_array(ep / "commands.npy", "commands", e["length"]))
        tens.append(fmt.load_array(ep / "tendons.npy", "tendons", e["length"]))
    return compute_stats(entries, cmds, tens)


def write_stats(root: str | Path, stats: dict[str, Any]) -> Path:
    path = Path(root) / fmt.STATS
    fmt.write_json_atomic(path, stats)
    return path


def load_stats(root: str | Path) -> dict[str, Any]:
    """Read ``stats.json``, checking that every normalisation key is present."""
    path = Path(root) / fmt.STATS
    if not path.exists():
        raise fmt.DatasetFormatError(path, "statistics file is missing; run `swim-flow demos stats DIR`")
    stats = fmt.read_json(path)
    for group in ("commands", "tendons"):
        block = stats.get(group) if isinstance(stats, dict) else None
        if not isinstance(block, dict):
            raise fmt.DatasetFormatError(path, f"missing the {group!r} block")
        for key in STAT_KEYS:
            vals = block.get(key)
            if not (isinstance(vals, list) and len(vals) == 2
                    and all(isinstance(v, (int, float)) for v in vals)):
                raise fmt.DatasetFormatError(path, f"{group}.{key} must be a list of 2 numbers, got {vals!r}")
    return stats


def format_stats(stats: dict[str, Any]) -> str:
    """Human-readable summary for the CLI."""
    lines = [f"episodes: {stats['n_episodes']}  per task: {stats['episodes_per_task']}  "
             f"conditions: {stats['conditions_per_task']}"]
    el = stats["episode_length"]
    lines.append(f"episode length (steps): min {el['min']} mean {el['mean']:.1f} max {el['max']} "
                 f"total {el['total_steps']}  per task mean {el['per_task_mean']}")
    for group in ("commands", "tendons"):
        b = stats[group]
        for d in range(2):
            lines.append(f"{group}[{d}]: " + "  ".join(f"{k} {b[k][d]:+.4f}" for k in STAT_KEYS))
    return "\n".join(lines)
