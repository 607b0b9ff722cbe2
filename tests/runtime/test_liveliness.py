"""transport.LivelinessSet on a real Zenoh session: tokens appear, disappear, and waits end."""

from __future__ import annotations

import threading
import time

from swim_flow import transport as T


def test_liveliness_set_tracks_tokens_and_waits() -> None:
    session = T.open_session({"mode": "peer", "listen": [f"tcp/127.0.0.1:{T.free_port()}"]})
    try:
        alive = T.LivelinessSet()
        lv = session.liveliness()
        sub = lv.declare_subscriber(T.alive_key("lvtest"), alive.on_sample, history=True)
        assert alive.missing({"a", "b"}) == {"a", "b"}
        # a wait that cannot succeed ends at its timeout, and one told to give up ends at once
        t0 = time.monotonic()
        assert not alive.wait(lambda: "a" in alive.names, 0.3)
        assert 0.25 <= time.monotonic() - t0 < 2.0
        assert not alive.wait(lambda: False, 30.0, give_up=lambda: True)
        # a token declared while we wait wakes the waiter
        tokens = {}
        timer = threading.Timer(0.2, lambda: tokens.update(a=lv.declare_token(T.alive_key("lvtest", "a"))))
        timer.start()
        assert alive.wait(lambda: "a" in alive.names, 10.0)
        timer.join()  # the token may be seen before declare_token has returned in the timer thread
        tokens["b"] = lv.declare_token(T.alive_key("lvtest", "b"))
        assert alive.wait(lambda: {"a", "b"} <= alive.names, 10.0) and alive.missing({"a", "b"}) == set()
        tokens.pop("a").undeclare()
        assert alive.wait(lambda: "a" not in alive.names, 10.0)
        assert alive.missing({"a", "b"}) == {"a"}
        alive.discard("b")
        assert alive.names == set()
        tokens.pop("b").undeclare()
        sub.undeclare()
    finally:
        session.close()
