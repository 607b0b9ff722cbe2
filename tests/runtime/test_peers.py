"""peers.Peers: from liveliness tokens and control messages to "start", "restarting" or "gone".

Times are passed in, so these run without processes; tests/runtime/test_hosts.py drives the same
logic with real launchers.
"""

from __future__ import annotations

from swim_flow.peers import Peers
from swim_flow.transport import RECORDER_ID


def _two_hosts() -> Peers:
    """This launcher ("a") runs cam; host "b" runs motor and policy; all alive."""
    p = Peers("a", {"cam"}, ["cam", "motor", "policy"], settle_s=2.0)
    for tag, nodes in (("a", ["cam"]), ("b", ["motor", "policy"])):
        p.launcher_token(tag, None, True)
        for n in nodes:
            p.launcher_token(tag, n, True)
            p.node_token(n, True, 0.0)
    return p


def test_restart_is_not_a_loss_whichever_comes_first():
    p = _two_hosts()
    p.node_token("motor", False, 10.0)  # the token goes first, the launcher's event follows
    p.control({"cmd": "event", "kind": "restarted", "node": "motor", "from": "b"})
    p.control({"cmd": "event", "kind": "done", "node": "policy", "from": "b"})  # event first ...
    p.node_token("policy", False, 10.0)  # ... then the token
    assert p.incident(100.0) is None
    p.node_token("motor", True, 11.0)
    p.node_token("motor", False, 20.0)  # a second vanish is not covered by the old event
    assert p.incident(21.9) is None
    inc = p.incident(22.0)
    assert inc is not None and inc.lost == ["motor"] and "within 2 s" in inc.text


def test_launcher_gone_takes_its_nodes_at_once_unless_it_left_or_the_run_stops():
    p = _two_hosts()
    p.node_token("motor", False, 5.0)
    p.launcher_token("b", None, False)
    inc = p.incident(5.0)
    assert inc.reason == "lost host 'b'" and inc.lost == ["motor", "policy"]
    assert p.incident(99.0) is inc  # latched: the first reason stays
    for msg in ({"cmd": "leaving", "from": "b"}, {"cmd": "stop", "from": "b"}):
        q = _two_hosts()
        q.control(msg)
        q.node_token("motor", False, 5.0)
        q.launcher_token("b", None, False)
        assert q.incident(50.0) is None, msg
    q = _two_hosts()
    q.launcher_token("a", None, False)  # our own token (closing session) is never a loss
    q.node_token("cam", False, 1.0)  # nor is a local node (its process exit tells)
    assert q.incident(50.0) is None


def test_remote_failure_and_failed_stop_are_incidents():
    p = _two_hosts()
    p.control({"cmd": "event", "kind": "failed", "node": "policy", "text": "exit code 1", "from": "b"})
    assert p.incident(0.0).reason == "node 'policy' failed on host 'b'"
    q = _two_hosts()
    q.control({"cmd": "stop", "from": "b", "failed": True, "reason": "lost host 'c'"})
    assert q.incident(0.0).reason == "stopped by host 'b': lost host 'c'"
    q = _two_hosts()
    q.control({"cmd": "stop", "from": "b", "failed": False, "reason": "Ctrl-C"})
    assert q.incident(0.0) is None


def test_start_waits_for_every_node_its_owner_and_every_recorder():
    p = Peers("a", {"cam"}, ["cam", "motor"])
    p.launcher_token("a", "cam", True)
    p.launcher_token("a", RECORDER_ID, True)
    assert p.start_missing({"cam"}) == ["motor", "the recorder of a"]
    p.launcher_token("b", "motor", True)
    assert p.start_missing({"cam"}) == ["motor", "the recorder of a"]  # owned, not ready yet
    assert p.start_missing({"cam", "motor"}) == ["the recorder of a"]
    p.recording_token("a", True)
    assert p.start_missing({"cam", "motor"}) == []
    q = Peers("b", {"motor"}, ["cam", "motor"])
    q.started_token()  # another launcher saw it all and started the run
    assert q.start_missing(set()) == []
