"""Writing conditions atomically, and rebuilding the index/stats from what is complete.

A condition is written into a hidden temp directory and renamed into place only after all of its
episodes and, last, ``condition.json`` are on disk. A killed generation therefore leaves either a
complete condition or a temp directory that the next run deletes; ``episodes.jsonl`` and
``stats.json`` are always rebuilt from complete conditions, so nothing is duplicated or lost.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swim_demos import format as fmt


@dataclass
class _EpisodeBuffer:
    commands: list[np.ndarray] = field(default_factory=list)
    tendons: list[np.ndarray] = field(default_factory=list)
    anchors: list[np.ndarray] = field(default_factory=list)
    backbone: list[np.ndarray] = field(default_factory=list)
    frames_hash: Any = field(default_factory=hashlib.sha1)
    frame_bytes: int = 0


class ConditionWriter:
    """Stream the episodes of one condition to disk; ``commit`` makes them visible atomically.

    Frames are PNG-encoded and written as they arrive (bounded memory); per-step numeric arrays
    are buffered (a few KiB per episode) and saved at ``end_episode``.
    """

    def __init__(self, root: str | Path, condition_id: str):
        self.root = Path(root)
        self.condition_id = condition_id
        self.final_dir = self.root / fmt.CONDITIONS / fmt.condition_dirname(condition_id)
        self.tmp_dir = self.root / fmt.CONDITIONS / f".tmp-{self.final_dir.name}-{os.getpid()}"
        if self.tmp_dir.exists():
            shutil.rmtree(self.tmp_dir)
        self.tmp_dir.mkdir(parents=True)
        self.episodes: list[dict[str, Any]] = []
        self._buf: _EpisodeBuffer | None = None
        self._ep_dir: Path | None = None
        self.write_seconds = 0.0
        self.frames_written = 0

    # ----- episode streaming --------------------------------------------------------------------
    def begin_episode(self) -> None:
        if self._buf is not None:
            raise RuntimeError("begin_episode called twice without end_episode")
        k = len(self.episodes)
        self._ep_dir = self.tmp_dir / f"ep{k}"
        (self._ep_dir / fmt.FRAMES).mkdir(parents=True)
        self._buf = _EpisodeBuffer()

    def _write_frame(self, name: str, frame: np.ndarray) -> None:
        assert self._ep_dir is not None and self._buf is not None
        t0 = time.perf_counter()
        data = fmt.encode_png(frame)
        (self._ep_dir / fmt.FRAMES / name).write_bytes(data)
        self._buf.frames_hash.update(data)
        self._buf.frame_bytes += len(data)
        self.write_seconds += time.perf_counter() - t0
        self.frames_written += 1

    def add_step(self, frame: np.ndarray, tendons: np.ndarray, command: np.ndarray,
                 anchors: np.ndarray, backbone: np.ndarray) -> None:
        """One 10 Hz step: the observation *before* ``command`` is applied, and the command."""
        if self._buf is None:
            raise RuntimeError("add_step before begin_episode")
        self._write_frame(fmt.frame_name(len(self._buf.commands)), frame)
        self._buf.commands.append(np.asarray(command, np.float32).reshape(2))
        self._buf.tendons.append(np.asarray(tendons, np.float32).reshape(2))
        self._buf.anchors.append(np.asarray(anchors, np.float32).reshape(fmt.N_ANCHORS, 2))
        self._buf.backbone.append(np.asarray(backbone, np.float32))

    def end_episode(self, final_frame: np.ndarray, final_backbone: np.ndarray,
                    meta: dict[str, Any]) -> dict[str, Any]:
        """Save the arrays, the final frame, and return the episode's index entry."""
        if self._buf is None or self._ep_dir is None:
            raise RuntimeError("end_episode before begin_episode")
        buf, ep_dir = self._buf, self._ep_dir
        if not buf.commands:
            raise ValueError(f"episode {len(self.episodes)} of {self.condition_id} has no steps")
        self._write_frame(fmt.FINAL_FRAME, final_frame)
        t0 = time.perf_counter()
        content = hashlib.sha1(buf.frames_hash.digest())
        for name in fmt.STEP_ARRAYS:
            arr = np.stack(getattr(buf, name)).astype(np.float32)
            fmt.save_npy(ep_dir / f"{name}.npy", arr)
            content.update(name.encode() + arr.tobytes())
        fmt.save_npy(ep_dir / "final_backbone.npy", np.asarray(final_backbone, np.float32))
        self.write_seconds += time.perf_counter() - t0
        k = len(self.episodes)
        entry = {
            **meta,
            "episode_id": fmt.episode_id(self.condition_id, k),
            "condition_id": self.condition_id,
            "path": f"{fmt.CONDITIONS}/{self.final_dir.name}/ep{k}",
            "index_in_condition": k,
            "length": len(buf.commands),
            "frame_bytes": buf.frame_bytes,
            "content_sha1": content.hexdigest(),
        }
        self.episodes.append(entry)
        self._buf, self._ep_dir = None, None
        return entry

    # ----- commit / abort ------------------------------------------------------------------------
    def commit(self, condition_meta: dict[str, Any]) -> Path:
        """Write ``condition.json`` last, then rename the directory into place (atomic)."""
        if self._buf is not None:
            raise RuntimeError("commit with an episode still open")
        meta = {**condition_meta, "condition_id": self.condition_id,
                "complete": True, "episodes": self.episodes}
        fmt.write_json_atomic(self.tmp_dir / fmt.CONDITION_META, meta)
        if self.final_dir.exists():  # a stale copy from an incompatible earlier run
            raise FileExistsError(f"{self.final_dir} already exists; refusing to overwrite it")
        os.replace(self.tmp_dir, self.final_dir)
        return self.final_dir

    def abort(self) -> None:
        shutil.rmtree(self.tmp_dir, ignore_errors=True)


# ----- scanning what is complete ----------------------------------------------------------------

def remove_partial(root: str | Path) -> list[Path]:
    """Delete temp directories left by killed workers; returns what was removed."""
    cdir = Path(root) / fmt.CONDITIONS
    removed = []
    if cdir.is_dir():
        for p in sorted(cdir.glob(".tmp-*")):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def completed_conditions(root: str | Path) -> dict[str, dict[str, Any]]:
    """condition_id -> condition.json of every complete condition directory."""
    cdir = Path(root) / fmt.CONDITIONS
    done: dict[str, dict[str, Any]] = {}
    if not cdir.is_dir():
        return done
    for d in sorted(cdir.iterdir()):
        if d.name.startswith(".") or not d.is_dir():
            continue
        meta = fmt.read_json(d / fmt.CONDITION_META)
        if not isinstance(meta, dict) or not meta.get("complete"):
            raise fmt.DatasetFormatError(d / fmt.CONDITION_META, "condition is not marked complete")
        cid = meta.get("condition_id")
        if cid in done:
            raise fmt.DatasetFormatError(d / fmt.CONDITION_META, f"duplicate condition id {cid!r}")
        done[cid] = meta
    return done


def rebuild_index(root: str | Path, order: list[str] | None = None) -> list[dict[str, Any]]:
    """Write ``episodes.jsonl`` from the complete conditions, in ``order`` (condition ids) first.

    Conditions not in ``order`` follow sorted by id, so the index is deterministic either way.
    """
    root = Path(root)
    done = completed_conditions(root)
    rank = {cid: i for i, cid in enumerate(order or [])}
    cids = sorted(done, key=lambda c: (rank.get(c, len(rank)), c))
    entries = [ep for cid in cids for ep in done[cid]["episodes"]]
    text = "".join(json.dumps(e, sort_keys=True) + "\n" for e in entries)
    fmt.write_bytes_atomic(root / fmt.EPISODES, text.encode())
    return entries


def create_manifest(root: str | Path, identity: dict[str, Any]) -> dict[str, Any]:
    """Start a dataset directory: the manifest is written first, with the run's identity."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    manifest = {"format": fmt.FORMAT_NAME, "format_version": fmt.FORMAT_VERSION,
                "status": "generating", "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "frame_encoding": "png", "image_shape": list(fmt.IMAGE_SHAPE),
                "control_dt": 0.1, "command_units": "N m, [left drive, right drive]",
                "generation": {"identity": identity}}
    fmt.write_json_atomic(root / fmt.MANIFEST, manifest)
    return manifest
