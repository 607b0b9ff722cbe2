"""Small deployment recordings written with the rerun SDK, with the entity paths of the real ones.

Same layout as a recorder's file with the trials harness's /referee appended: ``/<node>/<output>``
on the ``wall_time`` and ``seq`` timelines, the motors ticking at 10 Hz. The timing is exact by
construction, so what ``swim-flow compare`` derives from it (steps played, first command,
execution) is known.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

TICK_NS = 100_000_000
MS = 1_000_000


def _shape(k: float, n: int = 12) -> np.ndarray:
    """A planar backbone (n points from the base along +x) bent by ``k`` (0 = straight)."""
    s = np.linspace(0.0, 0.42, n)
    return np.stack([s * np.cos(k * s), np.sin(k * s) * s], axis=1)


FIRST_TICK_NS = 570 * MS
LOAD_NS = 10 * MS  # a message stamped less than this before a tick is loaded after it


def _first_tick_after(stamp: int) -> int:
    """The first motor tick that plays a message stamped at ``stamp``."""
    k = max(0, -(-(stamp + LOAD_NS - FIRST_TICK_NS) // TICK_NS))
    return FIRST_TICK_NS + k * TICK_NS


def write_run(path: str | Path, kind: str = "swim", *, start_ns: int = 1_800_000_000_000_000_000,
              success: bool = True, steps: int = 24, chunks: int = 2, play: int = 8,
              body: str | None = "referee", verdict: str | None = "referee", recording_id: str | None = None,
              blueprint: bool = True, referee_frame: str = "view") -> dict:
    """Write one run; returns the figures the comparison should find (steps, first command [s] ...).

    SWIM: the segmenter's first frame, a plan of ``steps`` commands sent as one sequence at 2.03 s,
    played open-loop. Direct: ``chunks`` policy chunks of 15 rows, ``play`` of each played, the next
    one stamped 5 ms before a tick that still holds (the motors load it one tick later).
    ``body``: "referee" (/referee/backbone), "twin" (/twin/truth) or None; ``verdict`` likewise.
    ``referee_frame``: "view" logs /referee/backbone as the trials harness does now, as the camera
    shows the table, (u, v) = (-y, -x); "table" as earlier trials did. /twin/truth is in the table frame.
    """
    import rerun as rr

    from swim_deploy.blueprints import deployment_blueprint

    rid = recording_id or f"{kind}-synthetic-{Path(path).stem}"
    rec = rr.RecordingStream("swim-flow", recording_id=rid)
    if blueprint:
        rec.save(str(path), default_blueprint=deployment_blueprint(kind))
    else:
        rec.save(str(path))
    seq: dict[str, int] = {}
    rng = np.random.default_rng(0)

    def at(t_ns: int, entity: str | None = None) -> None:
        rec.set_time("wall_time", timestamp=np.datetime64(start_ns + t_ns, "ns"))
        if entity is None:
            rec.disable_timeline("seq")
        else:
            seq[entity] = seq.get(entity, -1) + 1
            rec.set_time("seq", sequence=seq[entity])

    frame = (rng.random((12, 16, 3)) * 255).astype(np.uint8)
    for k in range(5):  # the first dataflow message, at 0: the run's start
        at(k * 250 * MS, "camera/frame")
        rec.log("/camera/frame", rr.Image(frame))
    rec.log("/motors/executed", rr.SeriesLines(names=["left", "right"]), static=True)

    commands: list[tuple[int, np.ndarray]] = []  # (stamp, rows) of each command message
    if kind == "swim":
        at(100 * MS, "segmenter/mask")
        rec.log("/segmenter/mask", rr.Image(frame[:, :, 0]))
        U = np.stack([np.linspace(0.01, 0.14, steps), np.linspace(0.002, 0.006, steps)], axis=1)
        for k in range(3):
            at(700 * MS + k * 400 * MS, "virtual_world/frame")
            rec.log("/virtual_world/frame", rr.Image(frame))
            rec.log("/virtual_world/query_frame", rr.Image(frame))
            at(700 * MS + k * 400 * MS + MS, "policy/latency")
            rec.log("/policy/latency", rr.Scalars([40.0, 0.0, 40.0, float("nan")]))
        at(2030 * MS, "virtual_world/plan")
        rec.log("/virtual_world/plan", rr.TextDocument(json.dumps(
            {"steps": steps, "queries": 3, "planning_s": 1.5, "policy_s": 0.12, "execution_s": steps * 0.1})))
        commands.append((2030 * MS, U))
        at(2030 * MS, "virtual_world/sequence")
        rec.log("/virtual_world/sequence", rr.Tensor(U.astype(np.float32)))
        played_rows = steps
    else:
        stamp = 1030 * MS
        for i in range(chunks):
            c = np.stack([np.full(15, 0.02 * (i + 1)), np.linspace(0.0, 0.01, 15) + 0.001 * i], axis=1)
            if i:  # the next chunk comes 5 ms before the tick after the previous one's last row
                stamp = _first_tick_after(commands[-1][0]) + play * TICK_NS - 5 * MS
            commands.append((stamp, c))
            at(stamp - 40 * MS, "policy/latency")
            rec.log("/policy/latency", rr.Scalars([30.0 + i, 0.0, 30.0 + i, 12.0]))
            at(stamp, "policy/chunk")
            rec.log("/policy/chunk", rr.Tensor(c.astype(np.float32)))
        played_rows = chunks * play

    # the motors: a tick every 100 ms from 0.5 s, hold zero until the first command, then the rows
    held = np.zeros(2)
    pending: list[np.ndarray] = []
    ci = 0
    t = FIRST_TICK_NS
    played = 0
    done_at = None
    last_cmd_ns = None
    first_row_at = None
    end = commands[-1][0] + (steps if kind == "swim" else play) * TICK_NS + 1500 * MS
    while t < end:
        while ci < len(commands) and commands[ci][0] <= t - LOAD_NS:
            rows = commands[ci][1]
            pending = [r for r in (rows if kind == "swim" else rows[:play])]
            ci += 1
        was_pending = bool(pending)
        if pending:
            held = pending.pop(0)
            played += 1
            first_row_at = first_row_at if first_row_at is not None else t
            last_cmd_ns = t
        at(t, "motors/executed")
        rec.log("/motors/executed", rr.Scalars(held.astype(np.float64)))
        if was_pending and not pending:  # the motor node sends it just after the tick's executed
            at(t + MS, "motors/played")
            rec.log("/motors/played", rr.TextLog("played the last row"))
        if was_pending and not pending and ci == len(commands) and done_at is None:
            done_at = t + MS
            at(done_at, "motors/done")
            rec.log("/motors/done", rr.TextLog("played to its end"))
        t += TICK_NS
    assert played == played_rows, (played, played_rows)

    n_body = 0
    if body is not None:  # the harness samples from before the run's start, the twin node from its own
        for tb in range(-300 * MS if body == "referee" else 0, end, TICK_NS):
            shape = _shape(6.0 * max(0.0, (tb - first_row_at) / (end - first_row_at)))
            if body == "referee":
                at(tb)
                drawn = np.column_stack([-shape[:, 1], -shape[:, 0]]) if referee_frame == "view" else shape
                rec.log("/referee/backbone", rr.LineStrips2D([drawn]))
            else:
                at(tb, "twin/truth")
                rec.log("/twin/truth", rr.Points2D(shape))
            n_body += 1
    doc = {"success": success, "task": "grasping", "reason": "wrapped 300 deg" if success else "wrap 10 deg is not beyond 290 deg",
           "metrics": {"wrap_deg": 300.0 if success else 10.0}, "condition_id": "grasping-test-0000"}
    if verdict == "referee":
        at(end)
        rec.log("/referee/verdict", rr.TextDocument(json.dumps(doc, indent=1)))
        rec.log("/referee/success", rr.Scalars([1.0 if success else 0.0]))
    elif verdict == "twin":
        at(end, "twin/referee")
        rec.log("/twin/referee", rr.TextDocument(json.dumps(doc, indent=1)))
    rec.flush()
    rec.disconnect()
    return {"recording_id": rid, "last_shape": shape if body is not None else None, "steps": played_rows, "first_command_s": commands[0][0] / 1e9,
            "execution_s": (last_cmd_ns - first_row_at + TICK_NS) / 1e9, "ticks": seq["motors/executed"] + 1,
            "body_rows": n_body, "start_ns": start_ns}
