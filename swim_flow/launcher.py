"""The launcher: one OS process per node, readiness, log forwarding, restarts, orderly stop.

Stop sequence: STOP on the control key -> grace period -> SIGTERM (process group) -> SIGKILL.
Children set PR_SET_PDEATHSIG themselves and run in their own process group, so nothing is
orphaned even when the launcher is SIGKILLed.

Several hosts: every launcher of a run declares ``@launcher/<tag>`` (plus one token per node it
runs) and watches the others (:mod:`swim_flow.peers`). A run starts once every node of the
dataflow is ready on some host and every recorder sees every node; a remote host that vanishes
(SIGKILL, crash, dropped link) or a remote node that vanishes without its launcher reporting a
restart or an end stops this host's run with exit code 1, after its consumers here got
``UPSTREAM_FAILED``.

Signals: from the moment ``run`` starts until the process exits, SIGINT/SIGTERM never meet
Python's default handlers (a Ctrl-C there used to kill the launcher with -SIGINT while it was
exiting). During start-up a stop is noticed within ~50 ms (not after the ready timeout); a second
Ctrl-C skips the nodes' grace period. Once the run has stopped (nodes gone, recording and
summary written) SIGINT/SIGTERM are ignored while the process exits: Python's finalisation puts
back SIG_DFL for signals that have Python handlers, so only SIG_IGN survives until the end.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import msgpack

from . import transport as T
from .dataflow import Dataflow
from .peers import Incident, Peers

log = logging.getLogger("swim_flow.launcher")


@dataclass
class RunOptions:
    stop_after: float | None = None
    record: str | None = None  # path, or None for the dataflow's default
    no_record: bool = False
    quiet: bool = False
    only: list[str] | None = None  # run just these node ids (multi-host set-ups)
    run_id: str | None = None
    summary: str | None = None
    status_every: float = 2.0
    out: TextIO = field(default_factory=lambda: sys.stderr)
    # embedding in a larger program: put the caller's SIGINT/SIGTERM handlers back after the run
    # (the CLI does not: a signal between the end of the run and process exit must not kill it)
    restore_signals: bool = False


@dataclass
class Proc:
    id: str
    popen: subprocess.Popen | None = None
    state: str = "pending"  # pending, starting, running, done, failed, restarting, stopped
    restarts: int = 0
    exit_code: int | None = None
    restart_at: float | None = None
    totals_in: dict[str, int] = field(default_factory=dict)
    totals_out: dict[str, int] = field(default_factory=dict)
    rejected: int = 0  # malformed / wrong-type messages the node dropped
    dropped: int = 0  # messages dropped on full input queues
    last: dict = field(default_factory=dict)  # latest stats of the current incarnation
    rate_in: float = 0.0
    rate_out: float = 0.0
    _prev: tuple[float, int, int] | None = None
    reader: threading.Thread | None = None


class Launcher:
    def __init__(self, df: Dataflow, opts: RunOptions) -> None:
        self.df, self.opts = df, opts
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_id = opts.run_id or f"{df.name}-{stamp}-{uuid.uuid4().hex[:6]}"
        if not re.fullmatch(r"[A-Za-z0-9_.~-]+", self.run_id):
            raise ValueError(f"run id {self.run_id!r} may only contain letters, digits, _ . ~ -")
        self.local = [n for n in df.nodes if opts.only is None or n.id in opts.only]
        self.procs = {n.id: Proc(n.id) for n in self.local}
        self.print_lock = threading.Lock()
        self.stop_reason: str | None = None
        self.exit_code = 0
        self.recorder: subprocess.Popen | None = None
        self.recording_path: Path | None = None
        self.recorder_counts: dict[str, int] = {}
        self.recording_complete = False  # the recorder finished: file closed, counts final
        rec = df.recording
        if not opts.no_record and (rec.enabled or opts.record):
            p = opts.record or rec.path or str(Path(rec.dir) / f"{df.name}-{stamp}.rrd")
            self.recording_path = Path(p)
        self._ready = T.LivelinessSet()
        self.tag = T.host_tag()
        self.peers = Peers(self.tag, set(self.procs), [n.id for n in df.nodes])
        self._stats_lock = threading.Lock()
        self._signals: list[int] = []  # signals received (handler appends; main loop acts)
        self._hurry = threading.Event()  # second Ctrl-C: skip the nodes' grace period
        self._started_run = False  # all nodes were ready and the run was started

    # ------------------------------------------------------------------ output
    def say(self, line: str) -> None:
        with self.print_lock:
            print(line, file=self.opts.out, flush=True)

    def _forward(self, name: str, stream: Any, tail: list[str]) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode(errors="replace").rstrip("\n")
            tail.append(line)
            del tail[:-60]
            self.say(f"[{name}] {line}")
        stream.close()

    # ------------------------------------------------------------------ zenoh side
    def _zenoh_child_cfg(self) -> dict:
        z = self.df.zenoh
        return {"mode": z.mode, "listen": list(z.node_listen), "multicast": z.multicast_scouting,
                "connect": [self.hub] + list(z.connect), "lease_ms": self._lease_ms()}

    def _lease_ms(self) -> int:
        return int(round(self.df.zenoh.lease_s * 1000))

    def _open(self) -> None:
        z = self.df.zenoh
        self.hub = f"tcp/127.0.0.1:{T.free_port()}"
        self.session = T.open_session({"mode": "peer", "listen": [self.hub] + list(z.listen),
                                       "connect": list(z.connect), "multicast": z.multicast_scouting,
                                       "lease_ms": self._lease_ms()})
        run, lv = self.run_id, self.session.liveliness()
        self._subs = [
            lv.declare_subscriber(T.ready_key(run), self._ready.on_sample, history=True),
            lv.declare_subscriber(T.alive_key(run), self._on_alive, history=True),
            lv.declare_subscriber(T.launcher_key(run), self._on_launcher, history=True),
            lv.declare_subscriber(T.recording_key(run), self._on_recording, history=True),
            lv.declare_subscriber(T.started_key(run), lambda _s: self.peers.started_token(), history=True),
            self.session.declare_subscriber(T.stats_key(run), self._on_stats),
            self.session.declare_subscriber(T.ctl_key(run), self._on_ctl),
        ]
        # who runs what, declared before anything is spawned (the other hosts read it)
        owned = list(self.procs) + ([T.RECORDER_ID] if self.recording_path else [])
        self._tokens = [lv.declare_token(T.launcher_key(run, self.tag))]
        self._tokens += [lv.declare_token(T.launcher_key(run, self.tag, n)) for n in owned]
        import zenoh

        # STOP and restart/failure events must not be dropped behind a saturated data link
        # (publishers default to CongestionControl.DROP) and must overtake queued frames
        self.ctl = self.session.declare_publisher(T.ctl_key(self.run_id), congestion_control=zenoh.CongestionControl.BLOCK,
                                                  priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)

    # zenoh callbacks: bookkeeping only
    def _on_alive(self, sample: Any) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self.peers.node_token(name, sample.kind == zenoh.SampleKind.PUT, time.monotonic())

    def _on_launcher(self, sample: Any) -> None:
        import zenoh

        tail = T.key_tail(sample.key_expr, T.launcher_key(self.run_id, ""))
        if tail and tail[0]:
            self.peers.launcher_token(tail[0], tail[1] if len(tail) > 1 else None,
                                      sample.kind == zenoh.SampleKind.PUT)

    def _on_recording(self, sample: Any) -> None:
        import zenoh

        tag = str(sample.key_expr).rsplit("/", 1)[-1]
        self.peers.recording_token(tag, sample.kind == zenoh.SampleKind.PUT)

    def _on_ctl(self, sample: Any) -> None:
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes())
        except Exception:
            return
        if isinstance(msg, dict):
            self.peers.control(msg)

    def _publish(self, msg: dict) -> None:
        """A control message to every process of the run, on every host, signed with our tag."""
        self.ctl.put(msgpack.packb({**msg, "from": self.tag}))

    def _on_stats(self, sample: Any) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            st = msgpack.unpackb(sample.payload.to_bytes(), strict_map_key=False)
        except Exception:
            return
        if name == T.RECORDER_ID:
            self.recorder_counts = dict(st.get("counts", {}))
            return
        p = self.procs.get(name)
        if p is None:
            return
        with self._stats_lock:
            if st.get("inc") != p.restarts:
                return
            p.last = st

    def _read_final_counts(self) -> None:
        """The recorder's final per-topic counts, from the file it writes after its last flush.

        Its live stats arrive over Zenoh every 0.5 s and its final one as it exits, which can
        reach us after the report (or never); the file cannot, so the report counts what was written."""
        path = Path(f"{self.recording_path}.counts.json")
        try:
            final = json.loads(path.read_text())
        except (OSError, ValueError):
            return  # no file (the recorder was killed): the last live stats stand
        if not isinstance(final, dict) or final.get("run_id") != self.run_id:
            return  # not a counts file, or an earlier run's
        counts = final.get("counts")
        if isinstance(counts, dict):
            self.recorder_counts = {str(k): int(v) for k, v in counts.items()}
        self.recording_complete = (not final.get("incomplete") and not final.get("unrecorded")
                                   and self.recorder is not None and self.recorder.returncode == 0)

    def _fold_stats(self, p: Proc) -> None:
        """Add the finished incarnation's counts to the node's totals."""
        with self._stats_lock:
            for k, v in p.last.get("in", {}).items():
                p.totals_in[k] = p.totals_in.get(k, 0) + v
            for k, v in p.last.get("out", {}).items():
                p.totals_out[k] = p.totals_out.get(k, 0) + v
            p.rejected += int(p.last.get("rejected", 0))
            p.dropped += int(p.last.get("dropped", 0))
            p.last = {}

    # ------------------------------------------------------------------ processes
    def _spawn_env(self, extra: dict[str, str]) -> dict[str, str]:
        env = dict(os.environ)
        env.update(extra)
        env["PYTHONUNBUFFERED"] = "1"
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join([root, str(self.df.path.parent.resolve())] +
                                            ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        return env

    def _popen(self, name: str, module: str, cfg_env: str, cfg: dict, extra_env: dict[str, str]) -> subprocess.Popen:
        env = self._spawn_env(extra_env)
        env[cfg_env] = json.dumps(cfg)
        pop = subprocess.Popen([sys.executable, "-m", module], env=env, stdin=subprocess.DEVNULL,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        return pop

    def _node_cfg(self, nid: str) -> dict:
        n = self.df.node(nid)
        neighbours = {i.node for i in n.inputs.values() if i.node} | set(self.df.downstream(nid))
        neighbours.discard(nid)
        wait_for = sorted(neighbours) + ([T.RECORDER_ID] if self.recording_path else [])
        return {
            "run_id": self.run_id, "node_id": nid, "module": n.ref.module if n.ref else None,
            "file": n.ref.file if n.ref else None, "params": n.params,
            "inputs": {p: {"node": i.node, "output": i.output, "period_s": i.period_s,
                           "queue_size": 1 if i.period_s is not None else i.queue_size, "drop": i.drop}
                       for p, i in n.inputs.items()},
            "outputs": n.outputs, "zenoh": self._zenoh_child_cfg(), "wait_for": wait_for,
            "congestion_control": self.df.zenoh.congestion_control,
            "incarnation": self.procs[nid].restarts, "launcher_pid": os.getpid(),
            "ready_timeout_s": self.df.stop.ready_timeout_s, "nice": n.nice,
        }

    def _start_node(self, nid: str) -> None:
        p = self.procs[nid]
        p.tail = []  # type: ignore[attr-defined]
        p.popen = self._popen(nid, "swim_flow._node_main", "SWIM_FLOW_NODE", self._node_cfg(nid), self.df.node(nid).env)
        p.state = "starting"
        p.exit_code = None
        p.reader = threading.Thread(target=self._forward, args=(nid, p.popen.stdout, p.tail), daemon=True)
        p.reader.start()

    def _start_recorder(self) -> None:
        assert self.recording_path is not None
        self.recording_path.parent.mkdir(parents=True, exist_ok=True)
        topics = []
        for n in self.df.nodes:
            for o in n.outputs:
                decl = n.spec.outputs.get(o) if n.spec else None
                topics.append({"node": n.id, "output": o, "types": [t.TYPE for t in decl.types] if decl else []})
        cfg = {"run_id": self.run_id, "path": str(self.recording_path), "topics": topics,
               "jpeg_quality": self.df.recording.jpeg_quality, "blueprint": self.df.recording.blueprint,
               "zenoh": self._zenoh_child_cfg(), "launcher_pid": os.getpid(), "dataflow": self.df.name,
               "nodes": [n.id for n in self.df.nodes], "tag": self.tag}
        self.recorder = self._popen(T.RECORDER_ID, "swim_flow.recorder", "SWIM_FLOW_RECORDER", cfg, {})
        self._rec_tail: list[str] = []
        self._rec_reader = threading.Thread(target=self._forward, args=("recorder", self.recorder.stdout, self._rec_tail),
                                            daemon=True)
        self._rec_reader.start()

    def _wait_start(self, timeout: float, procs_to_watch: list[subprocess.Popen]) -> list[str]:
        """Wait until the whole run (every host) may start; give up early on a stop signal, a dead
        local process or a lost host. Returns what is still missing."""
        def give_up() -> bool:
            return (bool(self._signals) or any(pp.poll() is not None for pp in procs_to_watch)
                    or self.peers.incident(time.monotonic()) is not None)

        self._ready.wait(lambda: not self.peers.start_missing(self._ready.names), timeout, poll=0.05,
                         give_up=give_up)
        with self._ready.cond:
            return self.peers.start_missing(set(self._ready.names))

    def _wait_ready(self, names: set[str], timeout: float, procs_to_watch: list[subprocess.Popen]) -> set[str]:
        """Wait until ``names`` are ready; give up early on a stop signal or a dead process."""
        self._ready.wait(lambda: names <= self._ready.names, timeout, poll=0.05,
                         give_up=lambda: bool(self._signals) or any(pp.poll() is not None for pp in procs_to_watch))
        return self._ready.missing(names)

    # ------------------------------------------------------------------ signals
    def _on_signal(self, signum: int, frame: Any) -> None:
        if self._signals and signum == signal.SIGINT and not self._hurry.is_set():
            self._hurry.set()
            try:
                self.say("swim-flow: second Ctrl-C: terminating the nodes now")
            except Exception:  # never let output trouble escape a signal handler
                pass
        self._signals.append(signum)

    def _signal_reason(self, during_startup: bool = False) -> str:
        why = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}.get(self._signals[0], "signal")
        return why + (" during start-up" if during_startup else "")

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        """Run the dataflow; returns the process exit code (0 ok, 1 node failure)."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self._open()
            if self.recording_path and not self._signals:
                self._start_recorder()
                # the recorder says alive (subscribed) and ready; nodes wait for its alive token
                missing = self._wait_ready({T.RECORDER_ID}, self.df.stop.ready_timeout_s, [self.recorder])
                if self._signals:
                    self.stop_reason = self._signal_reason(during_startup=True)
                    return self.exit_code
                if missing:
                    self.say("swim-flow: the recorder did not become ready:\n" + "\n".join(self._rec_tail[-20:]))
                    self.exit_code = 1
                    return self.exit_code
            for nid in self.procs:
                if self._signals:
                    break
                self._start_node(nid)
            t0 = time.monotonic()
            missing = self._wait_start(self.df.stop.ready_timeout_s, [p.popen for p in self.procs.values() if p.popen])
            if self._signals:
                self.stop_reason = self._signal_reason(during_startup=True)
                return self.exit_code
            incident = self.peers.incident(time.monotonic())
            if incident is not None:
                self._on_incident(incident)
                return self.exit_code
            if missing:
                dead = [p.id for p in self.procs.values() if p.popen and p.popen.poll() is not None]
                if not dead:
                    self._say_not_ready(missing)
                    self.exit_code = 1
                    return self.exit_code
            self._started_token = self.session.liveliness().declare_token(T.started_key(self.run_id))
            self._started_run = True
            for p in self.procs.values():
                if p.state == "starting":
                    p.state = "running"
            if not self.opts.quiet:
                remote = len(self.df.nodes) - len(self.procs)
                self.say(f"swim-flow: run {self.run_id} started ({len(self.procs)} nodes"
                         + (f" here as {self.tag}, {remote} on other hosts" if remote else "")
                         + f", ready in {time.monotonic() - t0:.2f} s)"
                         + (f", recording to {self.recording_path}" if self.recording_path else ""))
            self._loop()
        finally:
            try:
                self._shutdown()
            finally:
                # the run's outcome is final now; a late Ctrl-C must not turn it into -SIGINT
                for s, h in old.items():
                    signal.signal(s, h if self.opts.restore_signals else signal.SIG_IGN)
        return self.exit_code

    def _say_not_ready(self, missing: list[str]) -> None:
        here = [m for m in missing if m in self.procs]
        there = [m for m in missing if m not in self.procs]
        line = f"swim-flow: not ready after {self.df.stop.ready_timeout_s:.0f} s, waiting for: {', '.join(missing)}"
        if there and not here:
            line += " (other hosts: is each launcher running with the same --run-id and a reachable endpoint?)"
        self.say(line)

    def _on_incident(self, inc: Incident) -> None:
        """A remote host or node is gone, or failed: tell the consumers here, stop with code 1."""
        for n in inc.lost:
            self._publish({"cmd": "event", "kind": "lost", "node": n, "text": inc.reason})
        self.stop_reason = inc.reason
        self.exit_code = 1
        self.say(f"swim-flow: ERROR: {inc.text}")

    def _loop(self) -> None:
        start = time.monotonic()
        next_status = start + self.opts.status_every
        for p in self.procs.values():
            p._prev = (time.time(), 0, 0)
        finishing = {n.id for n in self.local if n.finishes_run}
        while True:
            now = time.monotonic()
            if self._signals:
                self.stop_reason = self._signal_reason()
                return
            if self.opts.stop_after is not None and now - start >= self.opts.stop_after:
                self.stop_reason = f"--stop-after {self.opts.stop_after:g} s"
                return
            incident = self.peers.incident(now)
            if incident is not None:
                self._on_incident(incident)
                return
            for p in self.procs.values():
                if p.restart_at is not None and now >= p.restart_at:
                    p.restart_at = None
                    self._start_node(p.id)
                    self._ready.discard(p.id)
                    p.state = "running"
                    continue
                if p.popen is None or p.state in ("done", "failed", "restarting"):
                    continue
                rc = p.popen.poll()
                if rc is None:
                    continue
                if p.reader:
                    p.reader.join(timeout=2)
                p.exit_code = rc
                self._fold_stats(p)
                if rc == 0:
                    p.state = "done"
                    self._publish({"cmd": "event", "kind": "done", "node": p.id})
                    if not self.opts.quiet:
                        self.say(f"swim-flow: node {p.id!r} finished")
                    continue
                cfgn = self.df.node(p.id)
                pol = cfgn.restart
                text = f"node {p.id!r} exited with code {rc}"
                if pol.policy == "on-failure" and p.restarts < pol.max_restarts:
                    p.restarts += 1
                    p.state = "restarting"
                    delay = pol.backoff_s * (2 ** (p.restarts - 1))
                    self.say(f"swim-flow: {text}; restarting in {delay:.2f} s (restart {p.restarts}/{pol.max_restarts})")
                    self._publish({"cmd": "event", "kind": "restarted", "node": p.id, "text": text})
                    p.restart_at = now + delay
                    continue
                p.state = "failed"
                self._publish({"cmd": "event", "kind": "failed", "node": p.id, "text": text})
                self.stop_reason = f"node {p.id!r} failed (exit code {rc})"
                self.exit_code = 1
                self.say(f"swim-flow: ERROR: {text}" + (f" after {p.restarts} restarts" if p.restarts else ""))
                return
            if finishing and all(self.procs[f].state == "done" for f in finishing):
                self.stop_reason = "finishing nodes done: " + ", ".join(sorted(finishing))
                return
            if all(p.state == "done" for p in self.procs.values()):
                self.stop_reason = "all nodes done"
                return
            if not self.opts.quiet and now >= next_status:
                self._print_status()
                next_status = now + self.opts.status_every
            time.sleep(0.02)

    def _print_status(self) -> None:
        parts = []
        now = time.time()
        with self._stats_lock:
            for p in self.procs.values():
                tin = sum(p.last.get("in", {}).values()) + sum(p.totals_in.values())
                tout = sum(p.last.get("out", {}).values()) + sum(p.totals_out.values())
                if p._prev is not None and now > p._prev[0]:
                    dt = now - p._prev[0]
                    p.rate_in, p.rate_out = (tin - p._prev[1]) / dt, (tout - p._prev[2]) / dt
                p._prev = (now, tin, tout)
                parts.append(f"{p.id} {p.state} in {p.rate_in:.0f}/s out {p.rate_out:.0f}/s")
        self.say("status: " + " | ".join(parts))

    # ------------------------------------------------------------------ stop
    def _shutdown(self) -> None:
        live = [p for p in self.procs.values() if p.popen and p.popen.poll() is None]
        try:  # first say that this launcher's departure is orderly (other hosts must not see a loss)
            self._publish({"cmd": "leaving"})
            if live:
                self._publish({"cmd": "stop", "failed": self.exit_code != 0, "reason": self.stop_reason})
        except Exception:
            pass
            # before the start no node code has run (nodes wait for @started), so no long grace
            grace = self.df.stop.grace_s if self._started_run else min(self.df.stop.grace_s, 0.5)
            self._escalate([p.popen for p in live], grace, hurry=True)
        for p in self.procs.values():
            if p.reader:
                p.reader.join(timeout=2)
            if p.state in ("running", "starting", "restarting"):
                self._fold_stats(p)
                p.state = "stopped"
        if self.recorder is not None:
            if self.recorder.poll() is None:
                self.recorder.send_signal(signal.SIGTERM)  # the recorder drains, flushes and exits
                self._escalate([self.recorder], 0.0, term_wait=10.0)
            self._rec_reader.join(timeout=2)  # its last lines (counts, warnings) before the report
            self._read_final_counts()
        self._report()
        try:
            self.session.close()
        except Exception:
            pass

    def _escalate(self, procs: list[subprocess.Popen], grace: float, term_wait: float = 2.0,
                  hurry: bool = False) -> None:
        """Wait ``grace`` for exit, then SIGTERM the process groups, then SIGKILL.

        ``hurry``: a second Ctrl-C cuts the grace period short (not used for the recorder, whose
        SIGTERM drain is what puts the last messages into the file).
        """
        for sig, wait in ((None, grace), (signal.SIGTERM, term_wait), (signal.SIGKILL, 2.0)):
            alive = [p for p in procs if p.poll() is None]
            if not alive:
                return
            if sig is not None:
                for p in alive:
                    try:
                        os.killpg(p.pid, sig)
                    except (ProcessLookupError, PermissionError):
                        pass
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.poll() is None for p in alive):
                if hurry and sig is None and self._hurry.is_set():
                    break
                time.sleep(0.02)

    def summary(self) -> dict:
        return {
            "run_id": self.run_id, "dataflow": self.df.name, "host": self.tag, "exit_code": self.exit_code,
            "stop_reason": self.stop_reason,
            "nodes": {p.id: {"state": p.state, "exit_code": p.exit_code, "restarts": p.restarts,
                             "in": p.totals_in, "out": p.totals_out, "rejected": p.rejected,
                             "dropped": p.dropped} for p in self.procs.values()},
            "recording": None if not self.recording_path else {
                "path": str(self.recording_path), "counts": self.recorder_counts,
                "complete": self.recording_complete,
                "exit_code": self.recorder.returncode if self.recorder else None},
        }

    def _report(self) -> None:
        s = self.summary()
        if self.opts.summary:
            Path(self.opts.summary).write_text(json.dumps(s, indent=2))
        if self.recording_path and self.recorder is not None and not self.recording_complete:
            self.say(f"swim-flow: WARNING: the recorder did not finish (exit code {self.recorder.returncode}): "
                     "the recording may miss its last messages and its footer (it still opens in the viewer)")
        if self.opts.quiet and self.exit_code == 0:
            return
        self.say(f"swim-flow: run stopped ({self.stop_reason or 'start-up failed'}), exit code {self.exit_code}")
        for p in self.procs.values():
            outs = ", ".join(f"{k}={v}" for k, v in p.totals_out.items()) or "-"
            self.say(f"  {p.id:<16} {p.state:<9} restarts={p.restarts} out: {outs}")
        if self.recording_path:
            total = sum(self.recorder_counts.values())
            self.say(f"  recording: {self.recording_path} ({total} messages in {len(self.recorder_counts)} topics)")
