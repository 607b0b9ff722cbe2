"""Read a swim-flow ``.rrd`` back (rerun-sdk 0.41: ``rerun.chunk.RrdReader``).

The one place that knows the reading API, which changed across Rerun versions (hence the pin).
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import UserError


class RrdError(UserError):
    """A file that is not a readable Rerun recording (not an .rrd, truncated, a directory ...)."""


def check_readable(path: str | Path) -> Any:
    """The ``RrdReader`` of ``path``, or a one-line error: FileNotFoundError for a missing file,
    :class:`RrdError` for anything that is not a readable recording with a recording store."""
    import errno
    import os

    from rerun.chunk import RrdReader

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path))
    if p.is_dir():
        raise RrdError(f"{path}: is a directory, not a Rerun recording (.rrd)")
    try:
        with warnings.catch_warnings():  # "no footer/manifest": a legacy file, still streamable
            warnings.simplefilter("ignore")
            reader = RrdReader(p)
            stores = reader.recordings()
    except (RuntimeError, ValueError, OSError) as exc:
        raise RrdError(f"{path}: not a readable Rerun recording (.rrd): {_reason(exc, p)}") from None
    if not stores:
        raise RrdError(f"{path}: holds no recording (only a blueprint?)")
    return reader


def load_chunks(path: str | Path) -> list[Any]:
    """Every chunk of the first recording in ``path`` (``rerun.chunk.Chunk``), read once into memory;
    a one-line :class:`RrdError` when the file is not a complete recording."""
    reader = check_readable(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return reader.stream().to_chunks()
    except (RuntimeError, ValueError, OSError) as exc:
        raise RrdError(f"{path}: not a readable Rerun recording (.rrd): {_reason(exc, Path(path))}") from None


def _reason(exc: BaseException, path: Path) -> str:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    for prefix in (f"Failed to read RRD file at {path}: ", "Failed to read RRD file: "):
        msg = msg.replace(prefix, "")
    return msg


def topic_counts(path: str | Path, timeline: str = "seq") -> dict[str, int]:
    """Rows per entity (``node/output``) on ``timeline``, i.e. messages recorded per topic."""
    from rerun.chunk import RrdReader

    counts: Counter[str] = Counter()
    for chunk in RrdReader(path).stream():
        if chunk.is_static or chunk.is_empty or timeline not in chunk.timeline_names:
            continue
        ent = chunk.entity_path.strip("/")
        if ent.startswith("__"):
            continue
        counts[ent] += chunk.num_rows
    return dict(counts)


def timelines(path: str | Path) -> set[str]:
    """All timeline names used in the recording."""
    from rerun.chunk import RrdReader

    names: set[str] = set()
    for chunk in RrdReader(path).stream():
        names.update(chunk.timeline_names)
    return names


def has_blueprint(path: str | Path) -> bool:
    """Whether the file carries a blueprint store (the layout of the views)."""
    from rerun.chunk import RrdReader

    return bool(RrdReader(path).blueprints())


def rows(path: str | Path, entity: str, component: str, timeline: str = "wall_time") -> list[tuple[int, object]]:
    """``(time, value)`` of every row of ``component`` (e.g. ``"Scalars:scalars"``,
    ``"TextDocument:text"``, ``"Points2D:positions"``) logged at ``entity`` (``node/output``),
    ordered by ``timeline`` (wall_time in ns since the epoch, seq as integers)."""
    from rerun.chunk import RrdReader

    return chunk_rows(RrdReader(path).stream(), entity, component, timeline)


def chunk_rows(chunks: Iterable[Any], entity: str, component: str,
               timeline: str = "wall_time") -> list[tuple[int, object]]:
    """:func:`rows` over chunks already read (e.g. by :func:`load_chunks`), without re-reading a file."""
    want = "/" + entity.strip("/")
    out: list[tuple[int, object]] = []
    for chunk in chunks:
        if chunk.is_static or chunk.entity_path != want or timeline not in chunk.timeline_names:
            continue
        rb = chunk.to_record_batch()
        if component not in rb.schema.names:
            continue
        times = rb.column(timeline).cast("int64").to_pylist()
        values = rb.column(component).to_pylist()
        out += [(t, v) for t, v in zip(times, values) if v is not None]
    return sorted(out, key=lambda tv: tv[0])
