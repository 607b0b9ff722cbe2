"""Test node: publishes malformed and wrong-typed messages between valid ones on `out`."""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param


@dataclass
class Params:
    valid: int = param(5, "valid Array messages to send", ge=1)


SPEC = NodeSpec(description="injects garbage", params=Params,
                inputs={"tick": Port(timer=True)}, outputs={"out": Port()})


def run(node, params: Params) -> None:
    import msgpack
    import numpy as np

    from swim_flow.messages import Text

    pub = node._pubs["out"]  # bypass encoding on purpose
    sent = 0
    for event in node:
        if event.type != "INPUT":
            continue
        pub.put(b"\x00garbage", attachment=b"\xc1\xc1 not msgpack")           # undecodable header
        pub.put(b"12345", attachment=None)                                   # no header at all
        pub.put(b"xyz", attachment=msgpack.packb({"v": 1, "type": "array", "seq": 1, "ts": 0, "src": "x",
                                                   "arrays": [["|O", [3], 24]]}))  # object dtype
        pub.put(b"ab", attachment=msgpack.packb({"v": 1, "type": "image", "seq": 1, "ts": 0, "src": "x",
                                                  "meta": {}, "arrays": [["|u1", [10, 10, 3], 300]]}))  # short
        node.send_output("out", Text("wrong type for a typed input"))
        node.send_output("out", np.array([sent], dtype=np.int64))
        sent += 1
        if sent >= params.valid:
            return
