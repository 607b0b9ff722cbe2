"""Read a swim-flow ``.rrd`` back (rerun-sdk 0.41: ``rerun.chunk.RrdReader``).

The one place that knows the reading API, which changed across Rerun versions (hence the pin).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path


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

    want = "/" + entity.strip("/")
    out: list[tuple[int, object]] = []
    for chunk in RrdReader(path).stream():
        if chunk.is_static or chunk.entity_path != want or timeline not in chunk.timeline_names:
            continue
        rb = chunk.to_record_batch()
        if component not in rb.schema.names:
            continue
        times = rb.column(timeline).cast("int64").to_pylist()
        values = rb.column(component).to_pylist()
        out += [(t, v) for t, v in zip(times, values) if v is not None]
    return sorted(out, key=lambda tv: tv[0])
