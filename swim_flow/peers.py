"""What a launcher knows about the other hosts of its run: who runs which node, who is alive.

A multi-host run has one launcher per host (``swim-flow run --nodes ... --run-id ...``). Each
launcher declares liveliness tokens ``@launcher/<tag>`` and ``@launcher/<tag>/<node>`` for the
nodes it runs, and publishes its nodes' fates on the control key (``done``, ``restarted``,
``failed``). :class:`Peers` turns those tokens and messages into two answers:

* :meth:`Peers.start_missing`: what the run still waits for before it may start (every node of
  the dataflow ready on some host, every recorder subscribed to every node);
* :meth:`Peers.incident`: a remote host or node that is *gone* (not restarting, not finished),
  or a remote failure, which stops this host's run with exit code 1.

Telling "restarting" from "gone": a remote node's token that vanishes is explained by its
launcher's event (``restarted``/``done``/``failed``) within :attr:`Peers.settle_s`; a remote
launcher whose token vanishes without having said ``leaving`` (or stopped the run) takes all
its nodes with it at once. The logic is pure (times are passed in) so it is tested directly;
the launcher feeds it from Zenoh callbacks.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from .transport import RECORDER_ID

#: Events a launcher publishes about its own nodes (``{"cmd": "event", "kind": ...}``).
EXPLAINED = ("done", "restarted")


@dataclass
class Incident:
    """Why this host's run must stop: ``text`` is the one line printed, ``lost`` the remote
    nodes that are gone (their consumers here get ``UPSTREAM_FAILED``)."""

    reason: str
    text: str
    lost: list[str] = field(default_factory=list)


class Peers:
    """Liveliness and control-message bookkeeping of one launcher (thread-safe)."""

    def __init__(self, tag: str, local: set[str], nodes: list[str], settle_s: float = 2.0) -> None:
        self.tag, self.local, self.nodes, self.settle_s = tag, set(local), list(nodes), settle_s
        self.lock = threading.Lock()
        self.launchers: set[str] = set()  # launcher tags whose token is alive
        self.owner: dict[str, str] = {}  # node id (or ~recorder) -> launcher tag, from owner tokens
        self.recorders: set[str] = set()  # tags of launchers that record
        self.recorded: set[str] = set()  # tags whose recorder has seen every node
        self.alive: set[str] = set()
        self.left: set[str] = set()  # launchers that said `leaving`
        self.started = False  # some launcher declared @started
        self.stopping = False  # a STOP was seen: departures are expected from now on
        self._pending: dict[str, float] = {}  # remote node -> when its token vanished unexplained
        self._explained: set[str] = set()  # remote nodes whose launcher explained an exit
        self._incident: Incident | None = None

    # ------------------------------------------------------------------ tokens
    def launcher_token(self, tag: str, node: str | None, present: bool) -> None:
        """``@launcher/<tag>`` (``node`` None) or ``@launcher/<tag>/<node>`` appeared/vanished."""
        with self.lock:
            if node is not None:
                if present:
                    self.owner[node] = tag
                    if node == RECORDER_ID:
                        self.recorders.add(tag)
                return  # owner tokens vanish with their launcher; its token says it all
            if present:
                self.launchers.add(tag)
            else:
                self.launchers.discard(tag)
                self._launcher_gone(tag)

    def _launcher_gone(self, tag: str) -> None:
        if tag == self.tag or tag in self.left or self.stopping or self._incident:
            return
        nodes = sorted(n for n, t in self.owner.items() if t == tag and n != RECORDER_ID)
        for n in nodes:
            self._pending.pop(n, None)
        self._incident = Incident(
            reason=f"lost host {tag!r}",
            text=f"lost host {tag!r}: its launcher's liveliness token vanished (killed, or the link "
                 f"dropped) with nodes {', '.join(nodes) or '(none)'}; stopping this host's run",
            lost=nodes)

    def node_token(self, node: str, present: bool, now: float) -> None:
        """``@alive/<node>`` appeared/vanished."""
        with self.lock:
            if present:
                self.alive.add(node)
                return
            self.alive.discard(node)
            if node in self.local or node == RECORDER_ID or node not in self.nodes:
                return
            if node in self._explained:
                self._explained.discard(node)
            elif not (self.stopping or self.owner.get(node) in self.left):
                self._pending[node] = now

    def recording_token(self, tag: str, present: bool) -> None:
        with self.lock:
            (self.recorded.add if present else self.recorded.discard)(tag)

    def started_token(self) -> None:
        with self.lock:
            self.started = True

    # ------------------------------------------------------------------ control messages
    def control(self, msg: dict) -> None:
        """A message on the run's control key (from any launcher, this one included)."""
        cmd, sender = msg.get("cmd"), msg.get("from")
        with self.lock:
            if cmd == "event":
                self._event(str(msg.get("kind")), str(msg.get("node")), str(msg.get("text") or ""))
            elif cmd == "stop":
                self.stopping = True
                if msg.get("failed") and sender not in (None, self.tag) and not self._incident:
                    why = msg.get("reason") or "a failure"
                    self._incident = Incident(reason=f"stopped by host {sender!r}: {why}",
                                              text=f"host {sender!r} stopped the run: {why}")
            elif cmd == "leaving" and sender is not None:
                self.left.add(str(sender))
                for n in [n for n, t in self.owner.items() if t == sender]:
                    self._pending.pop(n, None)

    def _event(self, kind: str, node: str, text: str) -> None:
        if node in self.local or node not in self.nodes:
            return
        if kind in EXPLAINED:
            if self._pending.pop(node, None) is None:
                self._explained.add(node)  # the event overtook the token's removal
        elif kind == "failed" and not self._incident:
            host = self.owner.get(node, "another host")
            self._incident = Incident(reason=f"node {node!r} failed on host {host!r}",
                                      text=f"node {node!r} failed on host {host!r}: {text}")

    # ------------------------------------------------------------------ answers
    def incident(self, now: float) -> Incident | None:
        """The first reason to stop (latched), or None; an unexplained vanish counts after settle_s."""
        with self.lock:
            if self._incident is None:
                late = sorted(n for n, t in self._pending.items() if now - t >= self.settle_s)
                if late and not self.stopping:
                    hosts = sorted({self.owner.get(n, "?") for n in late})
                    self._incident = Incident(
                        reason=f"lost node{'s' if len(late) > 1 else ''} {', '.join(late)}",
                        text=f"node{'s' if len(late) > 1 else ''} {', '.join(late)} of host "
                             f"{', '.join(hosts)} vanished and {'its' if len(hosts) == 1 else 'their'} launcher "
                             f"did not report a restart or an end within {self.settle_s:g} s; stopping "
                             f"this host's run",
                        lost=late)
            return self._incident

    def start_missing(self, ready: set[str]) -> list[str]:
        """What the run still waits for before it may start (empty: start)."""
        with self.lock:
            if self.started:
                return []
            missing = [n for n in self.nodes if n not in ready or n not in self.owner]
            missing += [f"the recorder of {t}" for t in sorted(self.recorders) if t not in self.recorded]
            return missing

    def remote(self) -> list[str]:
        """Nodes of the dataflow that other launchers run (as far as known)."""
        with self.lock:
            return sorted(n for n in self.nodes if n not in self.local)
