"""Message schema: round trips, and malformed input raises MessageError (never crashes, never unpickles)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from swim_flow import messages as M


def roundtrip(body, sim=None):
    payload, att = M.encode(body, M.Header(seq=7, stamp_ns=123, source="n", sim_time=sim))
    return M.decode(bytes(payload), att)


def test_image_roundtrip_keeps_bytes_shape_and_header():
    img = np.random.default_rng(0).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    h, b = roundtrip(M.Image(img, encoding="bgr8"), sim=1.5)
    assert isinstance(b, M.Image) and b.encoding == "bgr8"
    np.testing.assert_array_equal(b.data, img)
    assert (h.seq, h.stamp_ns, h.source, h.sim_time, h.type) == (7, 123, "n", 1.5, "image")


def test_array_with_names_units_and_points_and_text_and_record():
    chunk = np.arange(30, dtype=np.float32).reshape(15, 2)
    _, a = roundtrip(M.Array(chunk, names=["left", "right"], units="N", kind="command_chunk"))
    np.testing.assert_array_equal(a.data, chunk)
    assert a.names == ["left", "right"] and a.units == "N" and a.kind == "command_chunk"
    _, p = roundtrip(M.Points2D([[0.1, 0.2], [0.3, 0.4]], frame="normalised", labels=["tip", "base"]))
    assert p.frame == "normalised" and p.labels == ["tip", "base"] and p.points.shape == (2, 2)
    _, t = roundtrip(M.Text("hello", level="warn"))
    assert (t.text, t.level) == ("hello", "WARN")
    rec = {"objects": [{"shape": "cube", "pose": np.array([1.0, 2.0, 0.5])}], "task": "push"}
    _, r = roundtrip(M.Record(rec, schema="scene_spec"))
    assert r.schema == "scene_spec" and r.data["task"] == "push"
    np.testing.assert_array_equal(r.data["objects"][0]["pose"], [1.0, 2.0, 0.5])


def test_header_and_payload_are_separate_so_payload_is_raw_array_bytes():
    arr = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
    payload, att = M.encode(M.Image(arr), M.Header(1, 2, "s"))
    assert bytes(payload) == arr.tobytes()
    assert msgpack.unpackb(att)["arrays"] == [["|u1", [2, 2, 3], 12]]


@pytest.mark.parametrize("payload,att,why", [
    (b"", None, "attachment missing"),
    (b"x", b"\xc1", "not valid msgpack"),
    (b"x", msgpack.packb({"v": 99}), "not a swim-flow v1"),
    (b"abc", msgpack.packb({"v": 1, "type": "array", "seq": 1, "ts": 0, "src": "x", "arrays": [["|O", [3], 24]]}),
     "not allowed"),
    (b"ab", msgpack.packb({"v": 1, "type": "image", "seq": 1, "ts": 0, "src": "x", "arrays": [["|u1", [2, 2, 3], 12]]}),
     "does not match"),
    (b"", msgpack.packb({"v": 1, "type": "video", "seq": 1, "ts": 0, "src": "x"}), "unknown message type"),
    (b"\x01", msgpack.packb({"v": 1, "type": "image", "seq": 1, "ts": 0, "src": "x", "arrays": [["|u1", [1], 1]]}),
     "HxW"),
])
def test_malformed_messages_raise_message_error(payload, att, why):
    with pytest.raises(M.MessageError, match=why):
        M.decode(payload, att)


def test_bad_bodies_are_rejected_at_construction():
    with pytest.raises(M.MessageError, match="uint8"):
        M.Image(np.zeros((2, 2, 3), np.float32))
    with pytest.raises(M.MessageError, match="Nx2"):
        M.Points2D(np.zeros((3, 3)))
    with pytest.raises(M.MessageError, match="frame"):
        M.Points2D(np.zeros((1, 2)), frame="weird")
    with pytest.raises(M.MessageError, match="not allowed"):
        M.Array(np.array([object()]))
    with pytest.raises(M.MessageError, match="names"):
        M.Array(np.zeros((4, 2)), names=["a"])
