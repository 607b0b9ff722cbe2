"""Compare two deployment runs (SWIM and direct, or two of either) from their ``.rrd`` recordings.

Rerun 0.41 shows one recording per view, so two runs cannot sit side by side as two recordings.
:func:`compare` therefore writes, into ``out/``:

- ``compare.rrd``: one recording holding both runs under two prefixes (``/direct/...``,
  ``/swim/...``): every chunk of each input re-pathed with ``Chunk.with_entity_path`` and sent with
  ``RecordingStream.send_chunks``, saved with :func:`swim_deploy.blueprints.comparison_blueprint`
  as its default blueprint. Each chunk on ``wall_time`` also gets a ``trial_time`` duration
  timeline, ``wall_time`` minus the run's start (its first dataflow message), so both runs start
  at 0 and play in step; ``wall_time``, ``seq`` and ``log_time`` are kept as recorded.
- ``compare.png``: the true body shape over time of both runs (``/referee/backbone``, else the
  twin's ``/twin/truth``), the torques sent (``/motors/executed``) over trial time, and each
  outcome (``/referee/verdict``, else ``/twin/referee``) in the titles.
- a text comparison (:func:`summary_text`): outcome, steps played, policy queries, planning,
  first command, execution and policy time.

A run's deployment is told from its entities: a ``virtual_world`` node means SWIM, else direct.
"""

from __future__ import annotations

import json
import re
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swim_flow.errors import UserError
from swim_flow.rrd import chunk_rows, load_chunks

#: the duration timeline added to every chunk that is on wall_time: nanoseconds since the run's start
TRIAL_TIME = "trial_time"
#: where a run's true body shape can come from, in order of preference: (entity, component)
BODY_SOURCES = (("referee/backbone", "LineStrips2D:strips"), ("twin/truth", "Points2D:positions"))
#: where its outcome can come from: the trials harness's referee, else the twin node's own referee
VERDICT_SOURCES = ("referee/verdict", "twin/referee")
#: entities a recording must have to be compared
REQUIRED = ("motors/executed",)
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,39}$")


class CompareError(UserError):
    """Inputs that cannot be compared (a recording without the entities needed, bad names)."""


@dataclass
class Run:
    """One recording, read once, with what the comparison needs from it."""

    path: Path
    kind: str  # swim | direct
    name: str  # prefix in compare.rrd
    chunks: list = field(repr=False)
    entities: set[str] = field(repr=False)
    t0: int  # run start, ns since the epoch (wall_time of its first dataflow message)
    torque_t: np.ndarray  # s since t0
    torque: np.ndarray  # (ticks, axes) N m
    torque_names: list[str]
    body_source: str
    body_t: np.ndarray  # s since t0
    body: list[np.ndarray]  # (points, 2) in the table frame, m
    verdict: dict | None
    verdict_source: str | None
    plan: dict | None
    command_t: np.ndarray  # s: command messages the motors got (SWIM: the sequence; direct: each chunk)
    end_t: np.ndarray  # s: /motors/played and /motors/done events
    latency_ms: list[float]  # total per policy query
    queries_recorded: int = 0
    command_rows: list = field(default_factory=list, repr=False)  # (rows, axes) of each command message

    # --- derived figures -------------------------------------------------------------------------
    @property
    def tick_s(self) -> float:
        d = np.diff(self.torque_t)
        return float(np.median(d)) if d.size else 0.1

    @property
    def played_t(self) -> np.ndarray:
        """Times of the motor ticks that played a row of a command message.

        Message i (at c_i, rows C_i) is played from the first tick after c_i that sent C_i's first
        row (a tick stamped just after c_i may have chosen its row before the message was in), else
        from the first tick after c_i; until the first played/done event at or after c_i (``played``
        goes out in the same tick just after its ``executed``: half a tick of slack), or until the
        next message replaces it.
        """
        out: list[np.ndarray] = []
        half = 0.5 * self.tick_s
        for i, c in enumerate(self.command_t):
            ends = self.end_t[self.end_t >= c]
            stop = ends[0] + half if ends.size else np.inf
            if i + 1 < len(self.command_t):
                stop = min(stop, self.command_t[i + 1])
            window = np.flatnonzero((self.torque_t > c) & (self.torque_t <= stop))
            rows = self.command_rows[i] if i < len(self.command_rows) else None
            if window.size and rows is not None and rows.shape[0] and rows.shape[1] == self.torque.shape[1]:
                match = np.flatnonzero(np.all(np.isclose(self.torque[window], rows[0], rtol=1e-5, atol=1e-7), axis=1))
                if match.size:
                    window = window[match[0]:]
            out.append(self.torque_t[window])
        return np.concatenate(out) if out else np.zeros(0)

    @property
    def steps(self) -> int:
        return int(self.played_t.size)

    @property
    def execution_s(self) -> float | None:
        p = self.played_t
        return float(p[-1] - p[0] + self.tick_s) if p.size else None

    @property
    def first_command_s(self) -> float | None:
        return float(self.command_t[0]) if self.command_t.size else None

    @property
    def planning_s(self) -> float | None:
        return float(self.plan["planning_s"]) if self.plan and "planning_s" in self.plan else None

    @property
    def queries(self) -> int:
        if self.plan and "queries" in self.plan:
            return int(self.plan["queries"])
        return self.queries_recorded

    @property
    def policy_s(self) -> float | None:
        if self.latency_ms:
            return float(np.nansum(self.latency_ms)) / 1000.0
        if self.plan and "policy_s" in self.plan:
            return float(self.plan["policy_s"])
        return None

    @property
    def outcome(self) -> str:
        if self.verdict is None:
            return "unknown"
        return "success" if self.verdict.get("success") else "failure"

    @property
    def reason(self) -> str:
        if self.verdict is None:
            return f"no verdict in the recording (no /{' or /'.join(VERDICT_SOURCES)})"
        return str(self.verdict.get("reason", ""))


@dataclass
class Comparison:
    runs: list[Run]
    rrd: Path
    png: Path
    text: str
    seconds: float


# --- reading ---------------------------------------------------------------------------------------

def _internal(entity_path: str) -> bool:
    return entity_path.strip("/").split("/")[0].startswith("__")


def entities_of(chunks: list) -> set[str]:
    """``node/output`` of every entity with data (Rerun's own ``/__...`` entities left out)."""
    return {c.entity_path.strip("/") for c in chunks if not _internal(c.entity_path) and not c.is_empty}


def deployment_kind(entities: set[str]) -> str:
    """``swim`` when the recording has a ``virtual_world`` node, else ``direct``."""
    return "swim" if any(e.split("/")[0] == "virtual_world" for e in entities) else "direct"


def _run_start(chunks: list) -> int | None:
    """wall_time of the dataflow's first message (the /referee rows a harness appended after the
    run, sampled from before its start, do not count unless nothing else is there)."""
    import pyarrow.compute as pc

    own: list[int] = []
    other: list[int] = []
    for c in chunks:
        if c.is_static or c.is_empty or "wall_time" not in c.timeline_names or _internal(c.entity_path):
            continue
        t = pc.min(c.to_record_batch().column("wall_time").cast("int64")).as_py()
        if t is not None:
            (other if c.entity_path.startswith("/referee/") else own).append(t)
    return min(own) if own else (min(other) if other else None)


def _json_doc(path: Path, entity: str, value: Any) -> dict:
    text = value[0] if isinstance(value, list) and value else value
    try:
        doc = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise CompareError(f"{path}: /{entity} is not a JSON document ({exc})") from None
    if not isinstance(doc, dict):
        raise CompareError(f"{path}: /{entity} is not a JSON object")
    return doc


def _static_names(chunks: list, entity: str) -> list[str]:
    want = "/" + entity
    for c in chunks:
        if c.is_static and c.entity_path == want:
            rb = c.to_record_batch()
            if "SeriesLines:names" in rb.schema.names:
                vals = [v for v in rb.column("SeriesLines:names").to_pylist() if v]
                if vals:
                    return [str(n) for n in vals[-1]]
    return []


def load_run(path: str | Path, name: str | None = None) -> Run:
    """Read one deployment recording; a one-line error if it is not a recording or lacks what a
    comparison needs (the torques sent, and a true body shape)."""
    p = Path(path)
    chunks = load_chunks(p)
    ents = entities_of(chunks)
    missing = [e for e in REQUIRED if e not in ents]
    body_src = next(((e, comp) for e, comp in BODY_SOURCES if e in ents), None)
    if missing or body_src is None:
        need = [f"/{e}" for e in missing]
        if body_src is None:
            need.append(" or ".join(f"/{e}" for e, _ in BODY_SOURCES) + " (true body shape)")
        shown = ", ".join(f"/{e}" for e in sorted(ents)[:8]) + (" ..." if len(ents) > 8 else "")
        raise CompareError(f"{p}: not a deployment recording the comparison can use: it lacks "
                           f"{'; '.join(need)} (it has {len(ents)} entit{'y' if len(ents) == 1 else 'ies'}: {shown or 'none'})")
    t0 = _run_start(chunks)
    if t0 is None:
        raise CompareError(f"{p}: no data on the wall_time timeline (not a swim-flow recording?)")
    kind = deployment_kind(ents)

    def secs(rows: list) -> np.ndarray:
        return (np.array([t for t, _ in rows], dtype=np.int64) - t0) / 1e9 if rows else np.zeros(0)

    executed = chunk_rows(chunks, "motors/executed", "Scalars:scalars")
    if not executed:
        raise CompareError(f"{p}: /motors/executed has no torque rows on wall_time")
    torque = np.array([np.asarray(v, dtype=float) for _, v in executed])
    body_rows = chunk_rows(chunks, *body_src)
    if body_src[0] == "referee/backbone":  # LineStrips2D: one strip per row
        body_rows = [(t, v[0]) for t, v in body_rows if v]
    shapes = [np.asarray(v, dtype=float) for _, v in body_rows]
    if not shapes or any(s.ndim != 2 or s.shape[0] < 2 or s.shape[1] != 2 for s in shapes):
        raise CompareError(f"{p}: /{body_src[0]} holds no 2-D body shapes")
    shapes = to_table_frame(shapes)
    verdict = verdict_src = None
    for ent in VERDICT_SOURCES:
        rows = chunk_rows(chunks, ent, "TextDocument:text")
        if rows:
            verdict, verdict_src = _json_doc(p, ent, rows[-1][1]), ent
            break
    plan_rows = chunk_rows(chunks, "virtual_world/plan", "TextDocument:text")
    plan = _json_doc(p, "virtual_world/plan", plan_rows[-1][1]) if plan_rows else None
    cmd_entity = "virtual_world/sequence" if kind == "swim" else "policy/chunk"
    commands = chunk_rows(chunks, cmd_entity, "Tensor:data")
    ends = sorted(chunk_rows(chunks, "motors/played", "TextLog:text") + chunk_rows(chunks, "motors/done", "TextLog:text"))
    latency = [float(v[2]) for _, v in chunk_rows(chunks, "policy/latency", "Scalars:scalars") if len(v) > 2]
    replies = chunk_rows(chunks, "policy/reply", "TextDocument:text")
    queries = len(commands) if kind == "direct" else len(replies)
    return Run(p, kind, name or kind, chunks, ents, t0, secs(executed), torque,
               _static_names(chunks, "motors/executed") or [f"axis {i}" for i in range(torque.shape[1])],
               body_src[0], secs(body_rows), shapes, verdict, verdict_src, plan, secs(commands),
               secs(ends), latency, queries, [_tensor(v) for _, v in commands])


def _tensor(value: Any) -> np.ndarray | None:
    """A recorded ``Tensor:data`` cell as an array (None if it is not a 2-D tensor)."""
    cell = value[0] if isinstance(value, list) and value else value
    try:
        arr = np.asarray(cell["buffer"], dtype=float).reshape([int(n) for n in cell["shape"]])
    except (KeyError, TypeError, ValueError):
        return None
    return arr if arr.ndim == 2 else None


def to_table_frame(shapes: list[np.ndarray]) -> list[np.ndarray]:
    """Body shapes in the table frame (x along the robot at rest, metres).

    ``/twin/truth`` is in the table frame; ``/referee/backbone`` was too in earlier trials, and is
    now drawn as the camera shows the table, (u, v) = (-y, -x). The robot's first link is rigid
    along +x, so its direction tells which: along -v means the view's frame, turned back here.
    """
    first = np.median(np.array([s[1] - s[0] for s in shapes]), axis=0)
    if first[1] < -abs(first[0]):  # base link along -v: (u, v) = (-y, -x)
        return [np.column_stack([-s[:, 1], -s[:, 0]]) for s in shapes]
    return shapes


def parse_names(text: str | None) -> list[str] | None:
    """``--names a,b``: two distinct prefixes made of letters, digits, ``_`` and ``-``."""
    if text is None:
        return None
    names = [n.strip() for n in text.split(",")]
    if len(names) != 2 or not all(names):
        raise CompareError(f"--names: give two names separated by a comma (e.g. direct,swim), got {text!r}")
    for n in names:
        if not _NAME.match(n) or n.startswith("__"):
            raise CompareError(f"--names: {n!r} is not a usable prefix (a letter, then letters, digits, _ or -; "
                               f"at most 40)")
    if names[0] == names[1]:
        raise CompareError(f"--names: the two names must differ, got {text!r}")
    return names


def default_names(kinds: list[str]) -> list[str]:
    return kinds if kinds[0] != kinds[1] else [f"{kinds[0]}_1", f"{kinds[1]}_2"]


# --- the comparison recording ------------------------------------------------------------------------

def with_trial_time(chunk: Any, t0: int) -> Any:
    """The chunk with a ``trial_time`` duration timeline (wall_time - t0) beside its own timelines."""
    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import Chunk

    rb = chunk.to_record_batch()
    if TRIAL_TIME in rb.schema.names:
        rb = rb.drop_columns([TRIAL_TIME])
    wall = rb.schema.field("wall_time")
    values = pc.subtract(rb.column("wall_time").cast(pa.int64()), pa.scalar(t0, pa.int64())).cast(pa.duration("ns"))
    meta = {b"rerun:kind": b"index", b"rerun:index_name": TRIAL_TIME.encode()}
    if wall.metadata and b"rerun:is_sorted" in wall.metadata:  # a shift keeps wall_time's order
        meta[b"rerun:is_sorted"] = wall.metadata[b"rerun:is_sorted"]
    kinds = [(f.metadata or {}).get(b"rerun:kind") for f in rb.schema]
    at = kinds.index(b"data") if b"data" in kinds else len(kinds)  # index columns come before data
    out = Chunk.from_record_batch(rb.add_column(at, pa.field(TRIAL_TIME, pa.duration("ns"), metadata=meta), values))
    if len(out) != 1:  # an identified chunk round-trips as one chunk; anything else is a bug
        raise RuntimeError(f"re-timing {chunk.entity_path} gave {len(out)} chunks")
    return out[0]


def _prefixed(run: Run):
    for c in run.chunks:
        if _internal(c.entity_path):
            continue
        if not c.is_static and "wall_time" in c.timeline_names:
            c = with_trial_time(c, run.t0)
        yield c.with_entity_path(f"/{run.name}{c.entity_path}")


def write_comparison_rrd(runs: list[Run], path: Path) -> None:
    """Both runs under their prefixes in one recording, with the comparison blueprint as default."""
    import rerun as rr

    from .blueprints import comparison_blueprint

    tmp = path.with_name(path.name + ".tmp")
    rec = rr.RecordingStream("swim-flow", recording_id=f"compare-{'-'.join(r.name for r in runs)}-{time.time_ns()}")
    try:
        rec.save(str(tmp), default_blueprint=comparison_blueprint({r.name: r.kind for r in runs}, timeline=TRIAL_TIME))
        if hasattr(rec, "send_recording_name"):
            rec.send_recording_name(" vs ".join(f"{r.name} ({r.path.name})" for r in runs))
        for run in runs:
            rec.send_chunks(_prefixed(run))
        rec.flush()
    finally:
        rec.disconnect()
    tmp.replace(path)


# --- the plot --------------------------------------------------------------------------------------

def _title(run: Run, width: int = 58) -> str:
    head = f"{run.name}{'' if run.name == run.kind else f' ({run.kind})'}: {run.outcome.upper()}"
    return head + "\n" + "\n".join(textwrap.wrap(run.reason, width)[:2])


def snapshot_indices(shapes: list[np.ndarray], n: int) -> list[int]:
    """``n`` body shapes spread evenly over the motion (not over the clock: a run idles while it
    plans or waits), always the first and the last."""
    if len(shapes) <= n:
        return list(range(len(shapes)))
    same = all(s.shape == shapes[0].shape for s in shapes)
    moved = np.array([np.abs(b - a).mean() if same else 1.0 for a, b in zip(shapes[:-1], shapes[1:])])
    cum = np.concatenate([[0.0], np.cumsum(moved)])
    if cum[-1] <= 0:
        return [0, len(shapes) - 1]
    picks = np.searchsorted(cum, np.linspace(0.0, cum[-1], n), side="left")
    return sorted({0, len(shapes) - 1, *np.clip(picks, 0, len(shapes) - 1).tolist()})


def plot_comparison(runs: list[Run], path: Path, snapshots: int = 12) -> None:
    """Body shape over time (one panel per run, coloured by trial time) over the torques sent."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 8.6), layout="constrained")
    grid = fig.add_gridspec(2, len(runs), height_ratios=[1.35, 1])
    t_end = max(max(r.body_t.max(), r.torque_t.max()) for r in runs)
    norm, cmap = Normalize(0.0, max(t_end, 1e-3)), colormaps["viridis"]
    pts = np.concatenate([np.concatenate(r.body) for r in runs])
    # the table frame drawn as the camera sees it: -y to the right, x up (as in the trials' outcome plot)
    u, v = -pts[:, 1], pts[:, 0]
    pad = 0.03
    lo_u, hi_u, lo_v, hi_v = u.min() - pad, u.max() + pad, min(v.min(), 0.0) - pad, v.max() + pad
    body_axes = []
    for j, run in enumerate(runs):
        ax = fig.add_subplot(grid[0, j])
        body_axes.append(ax)
        for k in snapshot_indices(run.body, snapshots):
            s = run.body[k]
            ax.plot(-s[:, 1], s[:, 0], color=cmap(norm(run.body_t[k])), lw=1.6)
        tip = np.array([s[-1] for s in run.body])
        ax.scatter(-tip[:, 1], tip[:, 0], c=run.body_t, cmap=cmap, norm=norm, s=6, marker=".", label="tip, every sample")
        ax.set_xlim(lo_u, hi_u)
        ax.set_ylim(lo_v, hi_v)
        ax.set_aspect("equal")
        ax.set_title(_title(run), fontsize=9, color={"success": "tab:green", "failure": "tab:red"}.get(run.outcome, "0.3"))
        ax.set_xlabel("-y [m] (image right)")
        ax.set_ylabel("x [m] (image up)")
        ax.legend(loc="lower left", fontsize=7, title=f"/{run.body_source}", title_fontsize=7)
    fig.colorbar(ScalarMappable(norm, cmap), ax=body_axes, label="trial time [s]", shrink=0.85)
    ax = fig.add_subplot(grid[1, :])
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:purple"]
    styles = ["-", "--", ":", "-."]
    for j, run in enumerate(runs):
        for a in range(run.torque.shape[1]):
            name = run.torque_names[a] if a < len(run.torque_names) else f"axis {a}"
            ax.step(run.torque_t, run.torque[:, a], where="post", color=colours[j % 4], ls=styles[a % 4], lw=1.3,
                    label=f"{run.name} {name}")
        if run.first_command_s is not None:
            ax.axvline(run.first_command_s, color=colours[j % 4], lw=0.8, alpha=0.6)
    ax.set_xlabel("trial time [s] (each run from its first message; vertical lines: first command)")
    ax.set_ylabel("torque sent [N m]")
    ax.set_title("torque commands sent (/motors/executed)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.suptitle(" vs ".join(f"{r.name} ({r.path.name})" for r in runs), fontsize=11)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    tmp.replace(path)


# --- the text ---------------------------------------------------------------------------------------

def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def summary_text(runs: list[Run]) -> str:
    """The short text comparison printed by ``swim-flow compare``."""

    def steps(r: Run) -> str:
        planned = r.plan.get("steps") if r.plan else None
        return f"{r.steps}" + (f" (plan: {planned})" if planned is not None and planned != r.steps else "")

    rows = [
        ("deployment", lambda r: r.kind),
        ("outcome", lambda r: r.outcome),
        ("steps played", steps),
        ("policy queries", lambda r: str(r.queries)),
        ("planning [s]", lambda r: _fmt(r.planning_s) if r.kind == "swim" else "- (online)"),
        ("first command [s]", lambda r: _fmt(r.first_command_s)),
        ("execution [s]", lambda r: _fmt(r.execution_s)),
        ("policy latency sum [s]", lambda r: _fmt(r.policy_s)),
    ]
    w0 = max(len(k) for k, _ in rows)
    cols = [[r.name] + [f(r) for _, f in rows] for r in runs]
    widths = [max(len(c) for c in col) for col in cols]
    lines = [" " * w0 + "  " + "  ".join(c[0].ljust(w) for c, w in zip(cols, widths))]
    for i, (label, _) in enumerate(rows, start=1):
        lines.append(label.ljust(w0) + "  " + "  ".join(c[i].ljust(w) for c, w in zip(cols, widths)))
    for r in runs:
        lines.append(f"{r.name}: {r.outcome}: {r.reason}")
    return "\n".join(ln.rstrip() for ln in lines) + "\n"


# --- all of it ---------------------------------------------------------------------------------------

def compare(a: str | Path, b: str | Path, out: str | Path, names: list[str] | None = None) -> Comparison:
    """Read both recordings, write ``out/compare.rrd`` and ``out/compare.png``, return the text."""
    t_start = time.monotonic()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CompareError(f"--out {out}: exists and is not a directory")
    runs = [load_run(a), load_run(b)]
    for run, name in zip(runs, names or default_names([r.kind for r in runs])):
        run.name = name
    out.mkdir(parents=True, exist_ok=True)
    rrd, png = out / "compare.rrd", out / "compare.png"
    write_comparison_rrd(runs, rrd)
    plot_comparison(runs, png)
    return Comparison(runs, rrd, png, summary_text(runs), time.monotonic() - t_start)
