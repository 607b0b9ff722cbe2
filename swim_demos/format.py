"""On-disk layout of a demonstration dataset (format version 1); see docs/dataset.md.

Chosen so that (a) a training loop streams it cheaply: all numeric arrays of an episode are a
few small ``.npy`` files that are read once into memory, and frames are lossless PNGs decoded
on demand (~0.7 ms each, ~25 KiB, vs 192 KiB raw); and (b) anyone can inspect it with numpy,
an image viewer and a JSON reader. Every file that is written is written atomically (temp name
+ ``os.replace``) and a condition directory only appears once all its episodes are complete,
which is what makes generation resumable after a kill.

    DIR/
      manifest.json                 format name + version, generation config, status, counts
      episodes.jsonl                one JSON object per episode (index, rebuilt from conditions/)
      stats.json                    normalisation statistics (see swim_demos.stats)
      conditions/<condition_dir>/
        condition.json              scene spec, seed, expert search metrics; written last
        ep<k>/
          commands.npy  (T, 2)      float32 motor torques applied at steps 0..T-1
          tendons.npy   (T, 2)      float32 tendon lengths observed before each command
          anchors.npy   (T, 4, 2)   float32 body anchors, normalised image coords (u right, v down)
          backbone.npy  (T, L+1, 2) float32 backbone polyline in the table frame, metres
          final_backbone.npy (L+1, 2) float32 backbone after the last command
          frames/000000.png ...     256x256 RGB frame observed before each command
          frames/final.png          frame after the last command
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from swim_flow.errors import UserError

FORMAT_NAME = "swim-demos"
FORMAT_VERSION = 1

MANIFEST = "manifest.json"
EPISODES = "episodes.jsonl"
STATS = "stats.json"
CONDITIONS = "conditions"
CONDITION_META = "condition.json"
FRAMES = "frames"
FINAL_FRAME = "final.png"

#: Per-step arrays of an episode: name -> (dtype, trailing shape; None = any size).
STEP_ARRAYS: dict[str, tuple[str, tuple[int | None, ...]]] = {
    "commands": ("float32", (2,)),
    "tendons": ("float32", (2,)),
    "anchors": ("float32", (4, 2)),
    "backbone": ("float32", (None, 2)),
}
IMAGE_SHAPE = (256, 256, 3)
N_ANCHORS = 4
PNG_COMPRESSION = 1  # measured on real frames: same size as level 3 (~2.5 KiB), 1.3 ms encode, 0.3 ms decode


class DatasetFormatError(UserError, RuntimeError):
    """A dataset file is missing, corrupt, truncated or from an incompatible version.

    ``path`` is the offending file, so a user knows exactly what to regenerate or delete.
    """

    def __init__(self, path: str | Path, message: str):
        self.path = Path(path)
        super().__init__(f"{self.path}: {message}")


def condition_dirname(condition_id: str) -> str:
    """A filesystem-safe directory name for a condition id (ids come from the sampler)."""
    if not condition_id:
        raise ValueError("condition_id is empty: every sampled condition needs an id")
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", condition_id)
    if safe != condition_id:  # keep distinct ids distinct after sanitising
        safe += "-" + hashlib.sha1(condition_id.encode()).hexdigest()[:8]
    return safe


def episode_id(condition_id: str, k: int) -> str:
    return f"{condition_id}/ep{k}"


def frame_name(step: int) -> str:
    return f"{step:06d}.png"


def plain_json(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays (also nested in dicts and lists) as plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): plain_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    return obj


# ----- atomic writes ----------------------------------------------------------------------------

def write_bytes_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: Any) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def save_npy(path: Path, array: np.ndarray) -> None:
    """Plain ``np.save`` (no pickle) so the file memory-maps and opens in any numpy."""
    with open(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array), allow_pickle=False)


# ----- reading with errors that name the file ---------------------------------------------------

def read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetFormatError(path, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except FileNotFoundError:
        raise DatasetFormatError(path, "file is missing") from None
    except OSError as exc:
        raise DatasetFormatError(path, f"cannot read: {exc}") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetFormatError(path, f"corrupt or truncated JSON ({exc})") from None


def iter_jsonl(path: Path) -> Iterator[tuple[int, dict[str, Any]]]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise DatasetFormatError(path, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except FileNotFoundError:
        raise DatasetFormatError(path, "file is missing (an unfinished generation? rerun "
                                 "`swim-flow demos generate` with the same --out to resume)") from None
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise DatasetFormatError(path, f"line {lineno}: corrupt or truncated JSON ({exc})") from None
        if not isinstance(obj, dict):
            raise DatasetFormatError(path, f"line {lineno}: expected a JSON object")
        yield lineno, obj


def load_array(path: Path, name: str, length: int | None = None) -> np.ndarray:
    """Load one episode array and check dtype/shape against ``STEP_ARRAYS[name]``."""
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DatasetFormatError(path, "file is missing") from None
    except (ValueError, OSError, EOFError) as exc:
        raise DatasetFormatError(path, f"corrupt or truncated .npy ({exc})") from None
    dtype, trailing = STEP_ARRAYS[name]
    if arr.dtype != np.dtype(dtype):
        raise DatasetFormatError(path, f"dtype {arr.dtype}, expected {dtype}")
    if arr.ndim != 1 + len(trailing) or any(
        t is not None and s != t for s, t in zip(arr.shape[1:], trailing)
    ):
        want = "(T, " + ", ".join("N" if t is None else str(t) for t in trailing) + ")"
        raise DatasetFormatError(path, f"shape {arr.shape}, expected {want}")
    if length is not None and arr.shape[0] != length:
        raise DatasetFormatError(path, f"has {arr.shape[0]} steps, episodes.jsonl says {length}")
    if not np.all(np.isfinite(arr)):
        raise DatasetFormatError(path, "contains NaN or infinite values")
    return arr


def decode_png(path: Path) -> np.ndarray:
    """Read a frame as RGB uint8 (H, W, 3); a missing/corrupt file raises naming the file."""
    import cv2

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DatasetFormatError(path, "frame file is missing") from None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetFormatError(path, "corrupt or truncated PNG")
    if img.shape != IMAGE_SHAPE:
        raise DatasetFormatError(path, f"frame shape {img.shape}, expected {IMAGE_SHAPE}")
    return np.ascontiguousarray(img[:, :, ::-1])


def encode_png(rgb: np.ndarray) -> bytes:
    import cv2

    if rgb.dtype != np.uint8 or rgb.shape != IMAGE_SHAPE:
        raise ValueError(f"frame must be uint8 {IMAGE_SHAPE}, got {rgb.dtype} {rgb.shape}")
    ok, buf = cv2.imencode(".png", rgb[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def dataset_experts(manifest: dict[str, Any]) -> dict[str, str]:
    """task -> the expert variant a dataset was made with (only the non-default ones)."""
    return dict(manifest.get("generation", {}).get("identity", {}).get("experts", {}))


def check_manifest(root: Path) -> dict[str, Any]:
    """Read ``manifest.json`` and refuse other formats/versions with a message naming the file."""
    path = root / MANIFEST
    if not root.is_dir():
        raise DatasetFormatError(root, "dataset directory does not exist")
    manifest = read_json(path)
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise DatasetFormatError(path, f"not a {FORMAT_NAME} manifest (format={manifest.get('format') if isinstance(manifest, dict) else None!r})")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetFormatError(
            path, f"format version {version!r} is incompatible with this code (reads version "
            f"{FORMAT_VERSION}); regenerate the dataset with `swim-flow demos generate`")
    return manifest


def fingerprint_of(index_bytes: bytes, format_name: str = FORMAT_NAME, version: int = FORMAT_VERSION) -> str:
    """Dataset identity: hash of the index, which carries a content hash of every episode (of
    another format's index too, e.g. grounding scenes, named by ``format_name``/``version``)."""
    h = hashlib.sha256()
    h.update(f"{format_name}/{version}\n".encode())
    h.update(index_bytes)
    return h.hexdigest()[:16]
