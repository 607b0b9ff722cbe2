"""The node API: what a node's ``run(node, params)`` sees inside its own process.

A node is a tiny event loop over library code::

    def run(node: Node, params: Params) -> None:
        for event in node:
            if event.type is EventType.INPUT and event.id == "frame":
                node.send_output("out", transform(event.value))

Events: ``INPUT`` (a decoded message or a timer tick), ``INPUT_CLOSED`` (an upstream finished),
``UPSTREAM_RESTARTED`` / ``UPSTREAM_FAILED`` (sent by the launcher), and ``STOP`` (the last one).
Zenoh callbacks only hand raw bytes to a queue; decoding and all user code run in the node's
main thread, so a slow node never blocks Zenoh.
"""

from __future__ import annotations

import enum
import logging
import os
import signal
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Iterator

import msgpack

from . import messages as M
from . import transport as T
from .spec import NodeSpec

log = logging.getLogger("swim_flow.node")


class EventType(str, enum.Enum):
    INPUT = "INPUT"
    INPUT_CLOSED = "INPUT_CLOSED"
    UPSTREAM_RESTARTED = "UPSTREAM_RESTARTED"
    UPSTREAM_FAILED = "UPSTREAM_FAILED"
    STOP = "STOP"


#: Launcher events about a node -> the event its consumers get ("lost": its host vanished).
UPSTREAM_EVENTS = {"restarted": EventType.UPSTREAM_RESTARTED, "failed": EventType.UPSTREAM_FAILED,
                   "lost": EventType.UPSTREAM_FAILED}


@dataclass
class Event:
    """One event. For INPUT: ``id`` is the port, ``value`` the message body (None for timer ticks)."""

    type: EventType
    id: str | None = None
    value: Any = None
    header: M.Header | None = None
    upstream: str | None = None
    recv_ns: int | None = None  # wall time the transport delivered it (latency monitoring)


class Node:
    """Runtime side of one node process: Zenoh session, queues, timers, statistics."""

    def __init__(self, cfg: dict, spec: NodeSpec) -> None:
        self.id: str = cfg["node_id"]
        self.run_id: str = cfg["run_id"]
        self.spec = spec
        self.logger = logging.getLogger(self.id)
        self._cfg = cfg
        self._inputs: dict[str, dict] = cfg["inputs"]
        self._outputs: list[str] = cfg["outputs"]
        # per-input deques hold the data; `_wake` carries one token per arrival, which keeps arrival
        # order across inputs and wakes the main thread fast. queue.Queue, not SimpleQueue: CPython
        # 3.11's SimpleQueue.get(timeout) can wait forever when a signal interrupts it (recorder.py)
        self._lock = threading.Lock()
        self._wake: queue.Queue = queue.Queue()
        self._queues: dict[str, deque] = {}
        self._ctl: deque[Event] = deque()
        self._closed: set[str] = set()
        self._stopped = False
        self.stop_requested = False
        self.stats_in = {p: 0 for p in self._inputs}
        self.stats_out = {p: 0 for p in self._outputs}
        self.dropped = 0
        self.rejected = 0
        self._reject_logged: set[tuple[str, str]] = set()
        self._seq = {p: 0 for p in self._outputs}
        self._timers: list[threading.Thread] = []
        self._started = threading.Event()
        self._stop_seen = threading.Event()  # STOP arrived (also before the run started)
        self._alive = T.LivelinessSet()  # its cond also guards _started / _stop_seen
        self._finished_cleanly = False
        cc = cfg.get("congestion_control", "block")

        import zenoh

        self._session = T.open_session(cfg["zenoh"])
        self._pubs = {}
        for out in self._outputs:
            self._pubs[out] = self._session.declare_publisher(
                T.data_key(self.run_id, self.id, out),
                congestion_control=zenoh.CongestionControl.BLOCK if cc == "block" else zenoh.CongestionControl.DROP)
        self._subs = []
        for port, inp in self._inputs.items():
            maxlen = inp.get("queue_size", 10)
            self._queues[port] = deque(maxlen=maxlen if inp.get("drop", "oldest") == "oldest" else None)
            if inp.get("period_s") is None:
                key = T.data_key(self.run_id, inp["node"], inp["output"])
                self._subs.append(self._session.declare_subscriber(key, self._make_cb(port, maxlen, inp.get("drop", "oldest"))))
        self._subs.append(self._session.declare_subscriber(T.ctl_key(self.run_id), self._on_ctl))
        lv = self._session.liveliness()
        self._subs.append(lv.declare_subscriber(T.alive_key(self.run_id), self._alive.on_sample, history=True))
        self._subs.append(lv.declare_subscriber(T.started_key(self.run_id), self._on_started, history=True))
        self._stats_pub = self._session.declare_publisher(T.stats_key(self.run_id, self.id))
        self._tokens = [lv.declare_token(T.alive_key(self.run_id, self.id))]

    # ------------------------------------------------------------------ zenoh callbacks (no zenoh calls here)
    def _make_cb(self, port: str, maxlen: int, drop: str):
        q = self._queues[port]

        def cb(sample: Any) -> None:
            att = sample.attachment
            item = (sample.payload.to_bytes(), att.to_bytes() if att is not None else None, time.time_ns())
            with self._lock:
                if len(q) >= maxlen:
                    self.dropped += 1
                    if drop == "newest":
                        return
                q.append(item)  # a full deque(maxlen) drops its oldest entry
            self._wake.put(port)
        return cb

    def _on_ctl(self, sample: Any) -> None:
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes())
            cmd = msg.get("cmd")
        except Exception:
            return
        if cmd == "stop":
            self._push_ctl(Event(EventType.STOP))
            with self._alive.cond:
                self._stop_seen.set()
                self._alive.cond.notify_all()
        elif cmd == "event" and msg.get("node") in {i.get("node") for i in self._inputs.values()}:
            kind = UPSTREAM_EVENTS.get(msg.get("kind"))
            if kind is None:  # e.g. "done": the end of stream says it already
                return
            for port, inp in self._inputs.items():
                if inp.get("node") == msg["node"]:
                    self._push_ctl(Event(kind, id=port, value=msg.get("text"), upstream=msg["node"]))

    def _on_started(self, sample: Any) -> None:
        with self._alive.cond:
            self._started.set()
            self._alive.cond.notify_all()

    def _push_ctl(self, ev: Event) -> None:
        with self._lock:
            self._ctl.append(ev)
        self._wake.put(None)

    # ------------------------------------------------------------------ start-up handshake
    def wait_ready(self, timeout: float) -> bool:
        """Wait for the neighbours' (and recorder's) subscriptions, say ready, wait for the start.

        Returns False when STOP arrives first (Ctrl-C during start-up): the node then exits
        without running its code, instead of waiting out the ready timeout.
        """
        need = set(self._cfg.get("wait_for", []))
        deadline = time.monotonic() + timeout
        stopped = self._stop_seen.is_set
        if not self._alive.wait(lambda: need <= self._alive.names, timeout, give_up=stopped):
            if stopped():
                return False
            raise TimeoutError(f"peers not reachable: {sorted(self._alive.missing(need))}")
        self._tokens.append(self._session.liveliness().declare_token(T.ready_key(self.run_id, self.id)))
        if not self._alive.wait(self._started.is_set, deadline - time.monotonic(), give_up=stopped):
            if stopped():
                return False
            raise TimeoutError("the launcher did not start the run")
        for port, inp in self._inputs.items():
            if inp.get("period_s") is not None:
                t = threading.Thread(target=self._timer, args=(port, float(inp["period_s"])), daemon=True)
                t.start()
                self._timers.append(t)
        threading.Thread(target=self._stats_loop, daemon=True).start()
        return True

    def _timer(self, port: str, period: float) -> None:
        q = self._queues[port]
        nxt = time.monotonic()
        n = 0
        while not self._stopped:
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                nxt = time.monotonic()  # fell behind: do not burst
            n += 1
            with self._lock:
                if q and len(q) >= (q.maxlen or 1):
                    self.dropped += 1
                    continue
                q.append(("timer", n))
            self._wake.put(port)

    # ------------------------------------------------------------------ user API
    def __iter__(self) -> Iterator[Event]:
        while True:
            ev = self.next()
            if ev is None:
                return
            yield ev
            if ev.type is EventType.STOP:
                return

    def next(self, timeout: float | None = None) -> Event | None:
        """The next event, or None after STOP was delivered / on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._stopped:
                return None
            with self._lock:
                ev = self._ctl.popleft() if self._ctl else None
            if ev is not None:
                if ev.type is EventType.STOP:
                    self._stopped = self.stop_requested = True
                return ev
            left = None if deadline is None else deadline - time.monotonic()
            try:
                if left is not None and left <= 0:
                    port = self._wake.get_nowait()
                else:
                    port = self._wake.get(timeout=0.2 if left is None else min(left, 0.2))
            except queue.Empty:
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            if port is None:
                continue
            with self._lock:
                q = self._queues[port]
                if not q:
                    continue  # its entry was dropped (queue full, drop oldest)
                item = q.popleft()
            ev = self._to_event(port, item)
            if ev is not None:
                return ev

    def _to_event(self, port: str, item: tuple) -> Event | None:
        if item[0] == "timer":
            self.stats_in[port] += 1
            return Event(EventType.INPUT, id=port, value=None,
                         header=M.Header(seq=item[1], stamp_ns=time.time_ns(), source="timer", type="timer"))
        payload, att, recv_ns = item
        try:
            header, body = M.decode(payload, att)
        except M.MessageError as exc:
            self._reject(port, "malformed", str(exc))
            return None
        if header.eos:
            self._closed.add(port)
            msg_inputs = {p for p, i in self._inputs.items() if i.get("period_s") is None}
            if msg_inputs and msg_inputs <= self._closed and len(msg_inputs) == len(self._inputs):
                self._push_ctl(Event(EventType.STOP))
            return Event(EventType.INPUT_CLOSED, id=port, header=header, upstream=header.source)
        decl = self.spec.inputs.get(port)
        if decl is not None and decl.types and not isinstance(body, decl.types):
            self._reject(port, "wrong-type", f"got {header.type}, expected {M.type_names(decl.types)}")
            return None
        self.stats_in[port] += 1
        return Event(EventType.INPUT, id=port, value=body, header=header, upstream=header.source, recv_ns=recv_ns)

    def _reject(self, port: str, kind: str, why: str) -> None:
        self.rejected += 1
        if (port, kind) not in self._reject_logged:
            self._reject_logged.add((port, kind))
            self.logger.warning("dropping %s message on input %r: %s (further ones are counted, not logged)",
                                kind, port, why)
        else:
            self.logger.debug("dropped %s message on %r (%d rejected so far)", kind, port, self.rejected)

    def send_output(self, port: str, value: Any, *, sim_time: float | None = None) -> None:
        """Publish ``value`` (a message body, ndarray, str or dict) on output ``port``."""
        pub = self._pubs.get(port)
        if pub is None:
            raise KeyError(f"node {self.id!r} has no output {port!r} (outputs: {', '.join(self._outputs)})")
        body = M.coerce(value)
        decl = self.spec.outputs.get(port)
        if decl is not None and decl.types and not isinstance(body, decl.types):
            raise TypeError(f"output {port!r} carries {M.type_names(decl.types)}, not {body.TYPE}")
        self._seq[port] += 1
        payload, specs = M.encode_body(body)  # copy first, so the stamp is the moment of sending
        att = M.encode_header(body, M.Header(seq=self._seq[port], stamp_ns=time.time_ns(), source=self.id,
                                             sim_time=sim_time), specs)
        pub.put(payload, attachment=att)
        self.stats_out[port] += 1

    @property
    def wired_inputs(self) -> frozenset[str]:
        """The input ports this dataflow connects (a node can refuse to run without one it needs)."""
        return frozenset(self._inputs)

    @property
    def zenoh_endpoints(self) -> list[str]:
        """Endpoints this run's processes connect to (the launcher's hub first).

        For nodes that open a Zenoh session of their own for something else (e.g. the
        ``swim_zenoh`` CAN bus) and want it to stay on this run's loopback hub.
        """
        return list(self._cfg.get("zenoh", {}).get("connect", []))

    @property
    def params_dict(self) -> dict:
        return dict(self._cfg.get("params", {}))

    # ------------------------------------------------------------------ statistics / shutdown
    def _stats(self, final: bool = False) -> bytes:
        return msgpack.packb({"in": self.stats_in, "out": self.stats_out, "dropped": self.dropped,
                              "rejected": self.rejected, "inc": self._cfg.get("incarnation", 0),
                              "final": final, "t": time.time()})

    def _stats_loop(self) -> None:
        while not self._stopped:
            time.sleep(0.5)
            try:
                self._stats_pub.put(self._stats())
            except Exception:
                return

    def close(self, clean: bool) -> None:
        """Say end-of-stream on every output (clean exit only), publish final stats, close Zenoh."""
        self._stopped = True
        if self.rejected:
            self.logger.warning("in total %d malformed/wrong-type messages were rejected", self.rejected)
        try:
            if clean:
                import zenoh

                for port in self._pubs:
                    payload, att = M.encode_eos(self.id, self._seq[port] + 1)
                    # lossless even with `congestion_control: drop`: a lost EOS would leave the
                    # consumer waiting for INPUT_CLOSED forever
                    self._session.put(T.data_key(self.run_id, self.id, port), payload, attachment=att,
                                      congestion_control=zenoh.CongestionControl.BLOCK)
            self._stats_pub.put(self._stats(final=True))
            for t in self._tokens:
                t.undeclare()
        finally:
            self._session.close()


def _sigterm(signum: int, frame: Any) -> None:
    """First SIGTERM: unwind the node (its ``finally`` blocks run); later ones are ignored.

    A SIGKILLed launcher delivers PR_SET_PDEATHSIG once per launcher thread that exits, so a node
    gets a burst of SIGTERMs; a second SystemExit would cut its own clean-up short (a motor node
    idling its axes one by one). A daemon timer still makes a wedged node go away promptly.
    """
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    timer = threading.Timer(1.5, lambda: os._exit(143))
    timer.daemon = True
    timer.start()
    raise SystemExit(143)


def _set_nice(nice: int) -> None:
    """Apply the node's ``nice`` (a control loop keeps its 10 Hz under load); warn if not allowed."""
    if not nice:
        return
    try:
        os.nice(nice)
    except OSError as exc:  # lowering niceness needs CAP_SYS_NICE
        log.warning("cannot set nice %d (%s); running at the default priority", nice, exc.strerror)


def main() -> None:
    """Entry of a node process: ``python -m swim_flow._node_main`` (spec in $SWIM_FLOW_NODE); it
    ends through ``transport.run_then_exit`` (why: there)."""
    T.run_then_exit(_run_node_process)


def _run_node_process() -> None:
    import json
    import sys

    from . import registry
    from .spec import build_params

    cfg = json.loads(os.environ["SWIM_FLOW_NODE"])
    T.die_with_parent(cfg.get("launcher_pid"))
    # Zenoh's callback thread needs the GIL to hand a sample over; a short switch interval keeps it
    # from waiting up to 5 ms (the default) behind the node's main thread under load
    sys.setswitchinterval(0.001)
    signal.signal(signal.SIGTERM, _sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher owns Ctrl-C
    logging.basicConfig(level=cfg.get("log_level", "INFO"), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    _set_nice(int(cfg.get("nice") or 0))
    ref = registry.NodeRef(module=cfg.get("module"), file=cfg.get("file"))
    spec, mod = registry.load_spec(ref)
    params, errors = build_params(spec.params, cfg.get("params", {}))
    if errors:
        raise SystemExit("bad parameters: " + "; ".join(map(str, errors)))
    node = Node(cfg, spec)
    clean = False
    try:
        if node.wait_ready(cfg.get("ready_timeout_s", 30.0)):
            mod.run(node, params)
            clean = True
        else:
            node.logger.info("stopped during start-up")
    finally:
        node.close(clean)
