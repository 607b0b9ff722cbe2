"""The one message schema of swim-flow: typed bodies, a header, and their wire encoding.

Wire format (why: the header is tiny and decoded first, the payload is raw bytes that can be
handed to numpy without a copy or any unpickling):

* Zenoh *attachment* = msgpack map ``{"v", "type", "seq", "ts", "src", "sim", "eos", "meta",
  "arrays"}``; ``arrays`` lists ``[dtype, shape, nbytes]`` for each array of the body.
* Zenoh *payload* = the arrays' raw C-contiguous bytes, concatenated in that order, followed
  (for ``record`` bodies) by the msgpack-encoded record map.

Numpy arrays nested inside records travel as msgpack extension type 1 (dtype, shape, bytes).
No pickle anywhere: only a whitelist of plain numeric dtypes is accepted on decode.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Union

import msgpack
import numpy as np

WIRE_VERSION = 1
_NDARRAY_EXT = 1
#: dtypes allowed on the wire (never object / void / datetime).
ALLOWED_DTYPES = frozenset(
    np.dtype(t).str
    for t in (
        "bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64",
        "float16", "float32", "float64", "complex64", "complex128",
    )
)
POINT_FRAMES = ("normalised", "pixels", "world")
TEXT_LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")


class MessageError(ValueError):
    """A message that cannot be encoded or decoded (malformed, wrong type, bad array)."""


def _as_array(value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.str not in ALLOWED_DTYPES:
        raise MessageError(f"{what}: dtype {arr.dtype} is not allowed on the wire")
    return arr


@dataclass
class Image:
    """An image, HxWxC (C in 1, 3, 4) or HxW, uint8. ``encoding`` names the channel order."""

    data: np.ndarray
    encoding: str = "rgb8"
    TYPE: ClassVar[str] = "image"

    def __post_init__(self) -> None:
        self.data = _as_array(self.data, "Image.data")
        if self.data.dtype != np.uint8:
            raise MessageError(f"Image.data must be uint8, got {self.data.dtype}")
        if self.data.ndim not in (2, 3) or (self.data.ndim == 3 and self.data.shape[2] not in (1, 3, 4)):
            raise MessageError(f"Image.data must be HxW or HxWxC with C in 1,3,4, got shape {self.data.shape}")

    def _meta(self) -> dict:
        return {"encoding": self.encoding}


@dataclass
class Array:
    """A numeric array of any shape: vectors, command chunks (Hx2), sequences (Tx2), tendon lengths.

    ``names`` label the last axis (e.g. ``["left", "right"]``); ``units`` is one unit for all or
    one per name; ``kind`` is a free tag (``"command_chunk"``) that consumers may check.
    """

    data: np.ndarray
    names: list[str] | None = None
    units: str | list[str] | None = None
    kind: str | None = None
    TYPE: ClassVar[str] = "array"

    def __post_init__(self) -> None:
        self.data = _as_array(self.data, "Array.data")
        if self.names is not None:
            self.names = [str(n) for n in self.names]
            last = self.data.shape[-1] if self.data.ndim else 1
            if len(self.names) != last:
                raise MessageError(f"Array.names has {len(self.names)} entries but the last axis has {last}")
        if isinstance(self.units, (list, tuple)):
            self.units = [str(u) for u in self.units]
            if self.names is not None and len(self.units) != len(self.names):
                raise MessageError("Array.units must be one string or one per name")

    def _meta(self) -> dict:
        return {"names": self.names, "units": self.units, "kind": self.kind}


@dataclass
class Points2D:
    """A set of 2-D points (N x 2) in a named frame, with optional per-point labels."""

    points: np.ndarray
    frame: str = "pixels"
    labels: list[str] | None = None
    TYPE: ClassVar[str] = "points2d"

    def __post_init__(self) -> None:
        self.points = _as_array(self.points, "Points2D.points").astype(np.float64, copy=False)
        if self.points.size == 0:
            self.points = self.points.reshape(0, 2)
        if self.points.ndim != 2 or self.points.shape[1] != 2:
            raise MessageError(f"Points2D.points must be Nx2, got shape {self.points.shape}")
        if self.frame not in POINT_FRAMES:
            raise MessageError(f"Points2D.frame must be one of {POINT_FRAMES}, got {self.frame!r}")
        if self.labels is not None:
            self.labels = [str(x) for x in self.labels]
            if len(self.labels) != len(self.points):
                raise MessageError(f"Points2D.labels has {len(self.labels)} entries for {len(self.points)} points")

    def _meta(self) -> dict:
        return {"frame": self.frame, "labels": self.labels}


@dataclass
class Text:
    """A text line or event (``level`` as in logging: INFO, WARN, ERROR ...)."""

    text: str
    level: str = "INFO"
    TYPE: ClassVar[str] = "text"

    def __post_init__(self) -> None:
        if not isinstance(self.text, str):
            raise MessageError(f"Text.text must be str, got {type(self.text).__name__}")
        self.level = str(self.level).upper()
        if self.level not in TEXT_LEVELS:
            raise MessageError(f"Text.level must be one of {TEXT_LEVELS}, got {self.level!r}")

    def _meta(self) -> dict:
        return {"text": self.text, "level": self.level}


@dataclass
class Record:
    """A structured record (msgpack map): scene specs, object lists. ``schema`` names its kind."""

    data: dict
    schema: str | None = None
    TYPE: ClassVar[str] = "record"

    def __post_init__(self) -> None:
        if not isinstance(self.data, dict):
            raise MessageError(f"Record.data must be a dict, got {type(self.data).__name__}")

    def _meta(self) -> dict:
        return {"schema": self.schema}


Body = Union[Image, Array, Points2D, Text, Record]
MESSAGE_TYPES: dict[str, type] = {c.TYPE: c for c in (Image, Array, Points2D, Text, Record)}


@dataclass
class Header:
    """Metadata carried by every message."""

    seq: int
    stamp_ns: int
    source: str
    sim_time: float | None = None
    eos: bool = False
    type: str = ""

    @property
    def stamp(self) -> float:
        """Wall time of sending in seconds since the epoch."""
        return self.stamp_ns * 1e-9


def coerce(value: Any) -> Body:
    """Turn convenient Python values into a message body (ndarray -> Array, str -> Text, dict -> Record)."""
    if isinstance(value, tuple(MESSAGE_TYPES.values())):
        return value
    if isinstance(value, np.ndarray):
        return Array(value)
    if isinstance(value, str):
        return Text(value)
    if isinstance(value, dict):
        return Record(value)
    if isinstance(value, (list, tuple, int, float)) and not isinstance(value, bool):
        return Array(np.asarray(value))
    raise MessageError(f"cannot send a {type(value).__name__}; use one of {sorted(MESSAGE_TYPES)}")


def _ext_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = _as_array(obj, "record array")
        arr = np.ascontiguousarray(arr)
        return msgpack.ExtType(_NDARRAY_EXT, msgpack.packb([arr.dtype.str, list(arr.shape), arr.tobytes()]))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} in a record")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != _NDARRAY_EXT:
        raise MessageError(f"unknown msgpack extension type {code}")
    dtype, shape, raw = msgpack.unpackb(data)
    return _array_from(raw, 0, dtype, shape, len(raw))


def _array_from(buf: bytes | memoryview, offset: int, dtype: str, shape: list, nbytes: int) -> np.ndarray:
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise MessageError(f"dtype {dtype!r} is not allowed on the wire")
    if not isinstance(shape, (list, tuple)) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise MessageError(f"bad array shape {shape!r}")
    dt = np.dtype(dtype)
    count = math.prod(shape)
    if count * dt.itemsize != nbytes or offset + nbytes > len(buf):
        raise MessageError(f"array {dtype}{list(shape)} does not match its {nbytes} payload bytes")
    return np.frombuffer(buf, dtype=dt, count=count, offset=offset).reshape(shape)


def encode_body(body: Body) -> tuple[bytes | bytearray, list]:
    """The payload (raw array bytes, then any msgpack record) and the array specs for the header."""
    if isinstance(body, Image):
        arrays = [body.data]
    elif isinstance(body, Array):
        arrays = [body.data]
    elif isinstance(body, Points2D):
        arrays = [body.points]
    else:
        arrays = []
    arrays = [np.ascontiguousarray(a) for a in arrays]
    specs = [[a.dtype.str, list(a.shape), a.nbytes] for a in arrays]
    tail = b""
    if isinstance(body, Record):
        try:
            tail = msgpack.packb(body.data, default=_ext_default, use_bin_type=True)
        except (TypeError, ValueError) as exc:
            raise MessageError(f"record cannot be encoded: {exc}") from exc
    if len(arrays) == 1 and not tail:
        return arrays[0].tobytes(), specs  # Zenoh takes bytes/bytearray only: this is the one copy
    if not arrays:
        return tail, specs
    out = bytearray()
    for a in arrays:
        out += a.data.cast("B") if a.nbytes else b""
    out += tail
    return out, specs


def encode_header(body: Body, header: Header, specs: list) -> bytes:
    """The msgpack header that travels as the Zenoh attachment."""
    return msgpack.packb(
        {"v": WIRE_VERSION, "type": body.TYPE, "seq": header.seq, "ts": header.stamp_ns, "src": header.source,
         "sim": header.sim_time, "eos": header.eos, "meta": body._meta(), "arrays": specs},
        use_bin_type=True,
    )


def encode(body: Body, header: Header) -> tuple[bytes | bytearray, bytes]:
    """Encode ``body`` + ``header`` into (payload, attachment)."""
    payload, specs = encode_body(body)
    return payload, encode_header(body, header, specs)


def encode_eos(source: str, seq: int) -> tuple[bytes, bytes]:
    """The end-of-stream marker a node publishes on each output when it finishes cleanly."""
    att = msgpack.packb({"v": WIRE_VERSION, "type": "eos", "seq": seq, "ts": time.time_ns(),
                         "src": source, "sim": None, "eos": True, "meta": {}, "arrays": []})
    return b"", att


def decode(payload: bytes | memoryview, attachment: bytes | None) -> tuple[Header, Body | None]:
    """Decode a message; raises :class:`MessageError` for anything malformed. EOS gives body None."""
    if not attachment:
        raise MessageError("message has no swim-flow header (attachment missing)")
    try:
        h = msgpack.unpackb(attachment, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError(f"header is not valid msgpack: {exc}") from exc
    if not isinstance(h, dict) or h.get("v") != WIRE_VERSION:
        raise MessageError("header is not a swim-flow v1 header")
    try:
        header = Header(seq=int(h["seq"]), stamp_ns=int(h["ts"]), source=str(h["src"]),
                        sim_time=None if h.get("sim") is None else float(h["sim"]),
                        eos=bool(h.get("eos", False)), type=str(h["type"]))
        meta = h.get("meta") or {}
        specs = h.get("arrays") or []
        if not isinstance(meta, dict) or not isinstance(specs, list):
            raise MessageError("header meta/arrays have the wrong type")
        if header.eos:
            return header, None
        arrays, offset = [], 0
        for spec in specs:
            dtype, shape, nbytes = spec
            arrays.append(_array_from(payload, offset, dtype, shape, int(nbytes)))
            offset += int(nbytes)
        t = header.type
        if t == "image":
            body: Body = Image(arrays[0], encoding=str(meta.get("encoding", "rgb8")))
        elif t == "array":
            body = Array(arrays[0], names=meta.get("names"), units=meta.get("units"), kind=meta.get("kind"))
        elif t == "points2d":
            body = Points2D(arrays[0], frame=meta.get("frame", "pixels"), labels=meta.get("labels"))
        elif t == "text":
            body = Text(meta["text"], level=meta.get("level", "INFO"))
        elif t == "record":
            data = msgpack.unpackb(bytes(payload[offset:]), raw=False, ext_hook=_ext_hook, strict_map_key=False)
            body = Record(data, schema=meta.get("schema"))
        else:
            raise MessageError(f"unknown message type {t!r}")
    except MessageError:
        raise
    except Exception as exc:
        raise MessageError(f"malformed message: {type(exc).__name__}: {exc}") from exc
    return header, body


def type_names(types: tuple[type, ...] | None) -> str:
    """Human-readable list of accepted message types (``any`` when unrestricted)."""
    return "any" if not types else "|".join(t.TYPE for t in types)
