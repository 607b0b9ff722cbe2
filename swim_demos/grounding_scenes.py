"""Grounding scenes: first frames of fresh training layouts, each labelled with where its named
target sits, to train the target locator on more layouts than the demonstrations have.

Why: the demonstrations hold 32 reaching and 148 grasping layouts (twice that mirrored), and the
shipped locator's held-out reaching misses are layouts where it puts the target on a distractor of
the target's colour on the other side (docs/policy.md). A layout costs one reset and one render
(~15 ms) and no expert search; it carries no actions, so it supervises only the locator's
keypoint 0 (``train.grounding_scenes``), never the action head.

Honest by construction: layouts come from the sampler's *training* split, whose cell hash keeps
every target cell disjoint from the test split's (``spirob.sampling``), drawn with seeds from
``SCENE_SEED_BASE`` on so that none is a demonstration's layout, with the training phrasings only
(the held-out phrasings stay held out). ``confusers`` gives that share of layouts a distractor of
the target's colour and another shape (the sampler's option), the case the locator gets wrong.

    DIR/
      manifest.json        format, version, generation config, count, fingerprint; written last
      scenes.jsonl         one object per scene: scene_id, task, instruction, target_uv, frame, spec
      frames/<k>.png       256x256 RGB reset frame of the nominal camera
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swim_demos import format as fmt

FORMAT_NAME = "swim-grounding-scenes"
FORMAT_VERSION = 1
SCENES = "scenes.jsonl"
#: Sampler seeds of the scenes start here (the demonstrations use seed 0 and its redraws).
SCENE_SEED_BASE = 1000
#: Tasks whose instructions name an object (packing's name a direction).
TASKS = ("reaching", "grasping")


@dataclass(frozen=True)
class SceneGenConfig:
    out: str
    n: int = 4000
    tasks: tuple[str, ...] = TASKS
    seed: int = 0
    confusers: float = 0.5

    def validate(self) -> "SceneGenConfig":
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"n: must be a positive integer, got {self.n!r}")
        if not self.tasks:
            raise ValueError("tasks: at least one of " + ", ".join(TASKS))
        for t in self.tasks:
            if t not in TASKS:
                raise ValueError(f"tasks: {t!r} names no object to locate (expected one of {', '.join(TASKS)})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {self.seed!r}")
        from spirob.sampling import check_confusers

        check_confusers(self.confusers, "train")
        return self


def scene_spec(cfg: SceneGenConfig, k: int):
    """Scene ``k``'s layout: tasks in turn, each from its training split at sampler seed
    ``SCENE_SEED_BASE + seed``."""
    from spirob.sampling import get_condition

    task = cfg.tasks[k % len(cfg.tasks)]
    spec = get_condition(task, "train", k // len(cfg.tasks), seed=SCENE_SEED_BASE + cfg.seed,
                         confusers=cfg.confusers)
    return spec


def generate_scenes(cfg: SceneGenConfig, progress: bool = True) -> dict[str, Any]:
    """Render ``cfg.n`` scenes into ``cfg.out`` (replacing an unfinished one); returns the manifest.

    Refuses a finished directory of another configuration rather than overwriting it."""
    from swim_demos import sim

    cfg.validate()
    out = Path(cfg.out)
    man_path = out / fmt.MANIFEST
    if man_path.is_file():
        old = fmt.read_json(man_path)
        if isinstance(old, dict) and old.get("format") == FORMAT_NAME and old.get("config") == _config_dict(cfg):
            return old  # already made with this configuration
        raise fmt.DatasetFormatError(out, "holds finished grounding scenes of another configuration (or another "
                                     "dataset); choose another --out or delete it")
    if out.exists() and any(out.iterdir()) and not (out / "frames").is_dir():
        raise fmt.DatasetFormatError(out, "exists and is not an unfinished grounding-scenes directory; "
                                     "choose another --out")
    if (out / "frames").is_dir():
        shutil.rmtree(out / "frames")  # an unfinished run: frames without an index are redone
    (out / "frames").mkdir(parents=True)
    env = sim.make_env(render=True)
    rows = []
    it = range(cfg.n)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="grounding scenes", unit="scene", dynamic_ncols=True)
    try:
        for k in it:
            spec = scene_spec(cfg, k)
            obs = sim.reset(env, spec)
            tgt = spec.target
            uv = env.project(np.array([[tgt.x, tgt.y]]), z=tgt.height)[0]
            frame = f"frames/{k:06d}.png"
            fmt.write_bytes_atomic(out / frame, fmt.encode_png(obs.image))
            rows.append({"scene_id": k, "task": spec.task.value, "instruction": spec.instruction,
                         "target_uv": [float(uv[0]), float(uv[1])], "frame": frame,
                         "condition_id": spec.condition_id, "spec": spec.to_dict()})
    finally:
        env.close()
    index = "".join(json.dumps(fmt.plain_json(r), sort_keys=True) + "\n" for r in rows).encode()
    fmt.write_bytes_atomic(out / SCENES, index)
    manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "config": _config_dict(cfg),
                "count": len(rows), "fingerprint": fingerprint_of(index),
                "per_task": {t: sum(r["task"] == t for r in rows) for t in cfg.tasks}}
    fmt.write_json_atomic(man_path, manifest)
    return manifest


def _config_dict(cfg: SceneGenConfig) -> dict[str, Any]:
    d = asdict(cfg)
    d.pop("out")
    d["tasks"] = list(d["tasks"])
    d["seed_base"] = SCENE_SEED_BASE
    return d


def fingerprint_of(index_bytes: bytes) -> str:
    return fmt.fingerprint_of(index_bytes, FORMAT_NAME, FORMAT_VERSION)


class GroundingScenes:
    """Map-style dataset of grounding scenes: item ``i`` = {"image" uint8 (256, 256, 3),
    "instruction" str, "target_uv" float32 (2,), "task" str}; frames decoded on access."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        man_path = self.root / fmt.MANIFEST
        if not self.root.is_dir():
            raise fmt.DatasetFormatError(self.root, "grounding-scenes directory does not exist (make it with "
                                         "`swim-flow demos scenes --out DIR`)")
        manifest = fmt.read_json(man_path)
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
            raise fmt.DatasetFormatError(man_path, f"not a {FORMAT_NAME} manifest")
        if manifest.get("format_version") != FORMAT_VERSION:
            raise fmt.DatasetFormatError(man_path, f"format version {manifest.get('format_version')!r}; this code "
                                         f"reads {FORMAT_VERSION}: regenerate with `swim-flow demos scenes`")
        index_path = self.root / SCENES
        index = index_path.read_bytes() if index_path.is_file() else b""
        self.fingerprint = fingerprint_of(index)
        if self.fingerprint != manifest.get("fingerprint"):
            raise fmt.DatasetFormatError(index_path, f"fingerprint {self.fingerprint} differs from the manifest's "
                                         f"{manifest.get('fingerprint')!r} (edited or truncated); regenerate it")
        self.manifest = manifest
        self.rows: list[dict[str, Any]] = []
        for lineno, r in fmt.iter_jsonl(index_path):
            uv = np.asarray(r.get("target_uv", []), np.float64)
            if uv.shape != (2,) or not np.all(np.isfinite(uv)) or not isinstance(r.get("instruction"), str) \
                    or not isinstance(r.get("frame"), str):
                raise fmt.DatasetFormatError(index_path, f"line {lineno}: needs instruction (text), frame (path) "
                                             f"and target_uv (2 finite numbers)")
            self.rows.append(r)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        r = self.rows[i]
        return {"image": fmt.decode_png(self.root / r["frame"]), "instruction": r["instruction"],
                "target_uv": np.asarray(r["target_uv"], np.float32), "task": r["task"]}
