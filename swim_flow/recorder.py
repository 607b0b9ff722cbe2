"""The recorder process: every message of a run into one Rerun ``.rrd`` file.

Entities are ``/<node>/<output>``; each message is one ``rr.log`` row on the timelines
``wall_time`` and ``seq`` (and ``sim_time`` when the message carries one). Archetypes: images
-> Image, 2-D points -> Points2D, 1-D arrays -> Scalars (time series), N-D arrays -> Tensor,
text -> TextLog, records -> TextDocument (JSON). A blueprint lays the views out. On STOP or
SIGTERM the queue is drained, the file flushed and per-topic counts written next to it
(``<file>.counts.json``) and published to the launcher; a backstop bounds all of that, so the
recorder cannot outlive a killed launcher.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from typing import Any, Callable

import msgpack
import numpy as np

from . import messages as M
from . import transport as T

log = logging.getLogger("recorder")
VIEW_OF_TYPE = {"image": "image", "points2d": "points", "array": "series", "text": "text", "record": "doc"}


#: Queued messages at which the recorder says it is falling behind (then again at each doubling).
#: Nothing is dropped - a recording must be complete - so a backlog costs memory, and the user
#: should know before it costs the machine.
BACKLOG_WARN = 1000


def load_blueprint(ref: str) -> Any:
    """Call the dataflow's ``module:function`` blueprint factory (the domain's layout of its views)."""
    import importlib

    mod, _, fn = ref.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)()
    except Exception as exc:  # a bad factory must not cost the recording: fall back, loudly
        log.warning("recording.blueprint %s failed (%s: %s); using one view per topic", ref, type(exc).__name__, exc)
        return None


class Recorder:
    def __init__(self, cfg: dict) -> None:
        import rerun as rr

        self.cfg = cfg
        self.run_id = cfg["run_id"]
        self.path = cfg["path"]
        self.topics = {f"{t['node']}/{t['output']}": t for t in cfg["topics"]}
        self.kinds: dict[str, str] = {}
        for name, t in self.topics.items():
            if len(t["types"]) == 1:
                self.kinds[name] = VIEW_OF_TYPE[t["types"][0]]
        self.counts = {name: 0 for name in self.topics}
        self.jpeg_quality = int(cfg.get("jpeg_quality") or 0)
        self.custom_blueprint = load_blueprint(cfg["blueprint"]) if cfg.get("blueprint") else None
        self.rejected = 0
        self.unrecorded = 0  # received, but still queued when the drain cap ran out
        self.finished = False  # the file is flushed and the counts written
        self._backlog_warned = BACKLOG_WARN // 2  # warn at BACKLOG_WARN queued, then at each doubling
        # queue.Queue, not SimpleQueue: CPython 3.11's SimpleQueue.get(timeout) waits forever when a
        # signal (our SIGTERM) interrupts it past its deadline, and the recorder never finished
        # (killed, the file without its footer: the 'Missing RRD footer' flake under load)
        self.q: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self._series_named: set[str] = set()
        self.rec = rr.RecordingStream("swim-flow", recording_id=self.run_id)
        self.rec.save(self.path, default_blueprint=self.blueprint())
        self.rec.send_recording_name(self.run_id) if hasattr(self.rec, "send_recording_name") else None

    def blueprint(self) -> Any:
        import rerun.blueprint as rrb

        if self.custom_blueprint is not None:
            return self.custom_blueprint
        views: list[Any] = []
        for name, kind in sorted(self.kinds.items()):
            origin = "/" + name
            if kind in ("image", "points"):
                views.append(rrb.Spatial2DView(origin=origin, name=name))
            elif kind == "series":
                views.append(rrb.TimeSeriesView(origin=origin, name=name))
            elif kind == "tensor":
                views.append(rrb.TensorView(origin=origin, name=name))
            elif kind == "doc":
                views.append(rrb.TextDocumentView(origin=origin, name=name))
        views.append(rrb.TextLogView(origin="/", name="events"))
        return rrb.Blueprint(rrb.Grid(*views), collapse_panels=True)

    def on_sample(self, sample: Any) -> None:
        # Zenoh callback: copy bytes out and hand off; no decoding or Zenoh calls here.
        att = sample.attachment
        self.q.put((str(sample.key_expr), sample.payload.to_bytes(), att.to_bytes() if att is not None else None))

    def log_one(self, key: str, payload: bytes, att: bytes | None) -> None:
        import rerun as rr

        name = key.split("/", 2)[2]
        if name not in self.topics:
            return
        try:
            header, body = M.decode(payload, att)
        except M.MessageError as exc:
            self.rejected += 1
            if self.rejected == 1:
                log.warning("dropping malformed message on %s: %s (further ones are counted)", name, exc)
            return
        if body is None:  # end of stream
            return
        rec = self.rec
        rec.set_time("wall_time", timestamp=np.datetime64(header.stamp_ns, "ns"))
        rec.set_time("seq", sequence=header.seq)
        if header.sim_time is not None:
            rec.set_time("sim_time", duration=header.sim_time)
        else:
            rec.disable_timeline("sim_time")
        path = "/" + name
        kind = self._kind(body)
        if self.kinds.get(name) != kind:
            self.kinds[name] = kind
            rec.send_blueprint(self.blueprint())
        if isinstance(body, M.Image):
            img = rr.Image(body.data, color_model="BGR" if body.encoding.startswith("bgr") else None)
            if self.jpeg_quality and body.data.ndim == 3 and body.data.shape[2] == 3:
                img = img.compress(jpeg_quality=self.jpeg_quality)  # ~20x smaller camera streams
            rec.log(path, img)
        elif isinstance(body, M.Points2D):
            rec.log(path, rr.Points2D(body.points, labels=body.labels))
        elif isinstance(body, M.Array):
            if kind == "series":
                if body.names and name not in self._series_named:
                    rec.log(path, rr.SeriesLines(names=body.names), static=True)
                    self._series_named.add(name)
                rec.log(path, rr.Scalars(np.atleast_1d(body.data).astype(np.float64)))
            else:
                rec.log(path, rr.Tensor(body.data))
        elif isinstance(body, M.Text):
            rec.log(path, rr.TextLog(body.text, level=body.level))
        elif isinstance(body, M.Record):
            rec.log(path, rr.TextDocument(json.dumps(body.data, indent=1, default=_jsonable)))
        self.counts[name] = self.counts.get(name, 0) + 1

    @staticmethod
    def _kind(body: Any) -> str:
        if isinstance(body, M.Array):
            return "series" if body.data.ndim <= 1 and body.data.size <= 64 else "tensor"
        return VIEW_OF_TYPE[body.TYPE]

    def check_backlog(self) -> int | None:
        """Warn (once per doubling) when the queue holds BACKLOG_WARN or more messages; returns
        the backlog it warned about, else None."""
        n = self.q.qsize()
        if n < 2 * self._backlog_warned:
            return None
        self._backlog_warned = n
        log.warning("falling behind: %d received messages are waiting to be written (nothing is dropped; "
                    "memory grows until the recorder catches up)", n)
        return n

    #: after SIGTERM: wait this long for in-flight messages once the queue is empty
    QUIET_S = 0.3
    #: after SIGTERM: hard cap on draining the backlog (the launcher SIGKILLs after 10 s)
    DRAIN_CAP_S = 7.0

    def loop(self, stats_pub: Any) -> None:
        last_msg = time.monotonic()
        last_stats = 0.0
        stop_seen: float | None = None
        while True:
            try:
                item = self.q.get(timeout=0.05)
                self.log_one(*item)
                last_msg = time.monotonic()
            except queue.Empty:
                self.write_counts(incomplete=True)
            now = time.monotonic()
            if now - last_stats > 0.5:
                stats_pub.put(msgpack.packb({"counts": self.counts}))
                self.check_backlog()
                last_stats = now
            if self.stop.is_set():
                stop_seen = stop_seen or now
                # write the whole backlog (the nodes are gone, it is finite), then wait briefly
                # for in-flight messages; the old 3 s cap silently dropped a long backlog
                if self.q.empty() and now - last_msg > self.QUIET_S:
                    break
                if now - stop_seen > self.DRAIN_CAP_S:
                    self.unrecorded = self.q.qsize()
                    log.error("%d received messages were NOT written: the backlog did not drain within %.0f s",
                              self.unrecorded, self.DRAIN_CAP_S)
                    break

    #: after SIGTERM: the whole finish (drain, flush, counts, closing the session) ends within
    #: this, or the backstop ends the process (the launcher SIGKILLs after 10 s; when the launcher
    #: itself was killed nobody would, and a hung flush or close would leave an orphan)
    FINISH_CAP_S = 9.0

    def write_counts(self, **extra: Any) -> None:
        with open(self.path + ".counts.json", "w") as fh:
            json.dump({"run_id": self.run_id, "counts": self.counts, "rejected": self.rejected,
                       "unrecorded": self.unrecorded, **extra}, fh, indent=1)

    #: a flush slower than this is said (the file is still written: ``disconnect`` waits for it)
    FLUSH_WARN_S = 5.0

    def finish(self, stats_pub: Any) -> None:
        try:
            self.rec.flush(timeout_sec=self.FLUSH_WARN_S)
        except RuntimeError as exc:  # rerun's "Flush timed out": slow (a loaded machine), not lost
            log.warning("the recording's flush took over %.0f s (%s); still writing it",
                        self.FLUSH_WARN_S, exc)
        # closes the file sink once everything queued, and the footer, is written; the backstop
        # bounds it (a flush timeout used to raise past it, and past writing the counts)
        self.rec.disconnect()
        self.write_counts()
        self.finished = True
        stats_pub.put(msgpack.packb({"counts": self.counts, "final": True}))

    def on_backstop(self) -> None:
        """The finish overran ``FINISH_CAP_S``: say so, and keep the counts if they were not written."""
        if self.finished:
            log.warning("closing the Zenoh session hung; exiting (the recording was complete)")
        else:
            log.error("did not finish within %.0f s of SIGTERM (the recording's flush hung): "
                      "the file may miss its last messages", self.FINISH_CAP_S)
            try:
                self.write_counts(incomplete=True)
            except OSError as exc:
                log.error("could not write %s.counts.json: %s", self.path, exc)


class Backstop:
    """Ends the process ``seconds`` after ``arm()`` unless it exited first; ``on_fire`` runs
    just before. A thread, so a main thread stuck in native code (a flush, a session close)
    cannot delay it."""

    def __init__(self, seconds: float, on_fire: Callable[[], None], code: int = 1) -> None:
        self.seconds, self.on_fire, self.code = seconds, on_fire, code
        self._timer: threading.Timer | None = None

    def arm(self) -> None:
        if self._timer is None:
            self._timer = threading.Timer(self.seconds, self._fire)
            self._timer.daemon = True
            self._timer.start()

    def _fire(self) -> None:
        try:
            self.on_fire()
        finally:
            T.flush_and_exit(self.code)


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist() if o.size <= 1000 else f"<array {o.dtype} {list(o.shape)}>"
    if isinstance(o, (bytes, bytearray)):
        return f"<{len(o)} bytes>"
    return str(o)


def _say_when_all_seen(lv: Any, alive: T.LivelinessSet, cfg: dict, stop: threading.Event, tokens: list) -> None:
    """Declare ``@recording/<tag>`` once every node of the run, on any host, is seen: then each of
    them knows our subscription, and the launchers may start the run without losing a message."""
    need = set(cfg.get("nodes", []))
    if alive.wait(lambda: need <= alive.names, float("inf"), give_up=stop.is_set):
        try:
            tokens.append(lv.declare_token(T.recording_key(cfg["run_id"], cfg.get("tag", "local"))))
        except Exception:  # the session closed meanwhile: the run is over
            pass


def main() -> None:
    """Entry of the recorder process (config in $SWIM_FLOW_RECORDER); it ends through
    ``transport.run_then_exit`` once the file is closed (why: there)."""
    T.run_then_exit(_run_recorder_process)


def _run_recorder_process() -> None:
    cfg = json.loads(os.environ["SWIM_FLOW_RECORDER"])
    T.die_with_parent(cfg.get("launcher_pid"))
    logging.basicConfig(level="INFO", stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    r = Recorder(cfg)
    # The recorder ignores the nodes' STOP: the launcher SIGTERMs it after the nodes are gone, so
    # what they send while stopping is still recorded; SIGTERM = drain, flush, write counts, exit.
    backstop = Backstop(Recorder.FINISH_CAP_S, r.on_backstop)

    def on_term(*_: Any) -> None:
        r.stop.set()
        backstop.arm()

    signal.signal(signal.SIGTERM, on_term)
    session = T.open_session(cfg["zenoh"])
    run = cfg["run_id"]
    sub = session.declare_subscriber(f"{T.PREFIX}/{run}/*/*", r.on_sample)
    stats_pub = session.declare_publisher(T.stats_key(run, T.RECORDER_ID))
    lv = session.liveliness()
    tokens = [lv.declare_token(T.alive_key(run, T.RECORDER_ID)), lv.declare_token(T.ready_key(run, T.RECORDER_ID))]
    alive = T.LivelinessSet()
    subs = [lv.declare_subscriber(T.alive_key(run), alive.on_sample, history=True)]
    threading.Thread(target=_say_when_all_seen, args=(lv, alive, cfg, r.stop, tokens), daemon=True).start()
    try:
        r.loop(stats_pub)
    finally:
        r.finish(stats_pub)
        for t in tokens:
            t.undeclare()
        for s in [sub, *subs]:
            s.undeclare()
        session.close()


if __name__ == "__main__":
    main()
