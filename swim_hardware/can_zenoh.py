"""A python-can interface that carries CAN frames between processes over Zenoh.

There is no vcan on this machine and python-can's ``virtual`` bus is in-process only, so the
physical twin and the host driver meet on ``can.Bus(interface="swim_zenoh", channel="twin",
endpoint="tcp/127.0.0.1:7450", listen=True|False)`` (registered as a ``can.interface`` entry
point). It behaves as a CAN bus does: a frame sent by one bus instance reaches every *other*
instance on the channel (not the sender, unless ``receive_own_messages=True``), in order, with
the receiver's wall-clock time as timestamp (as SocketCAN stamps on reception).

Transport: one Zenoh peer session per bus, key ``swimcan/<channel>``, multicast scouting off,
explicit endpoints only, loopback only unless ``allow_remote=True``. The bus with
``listen=True`` listens on ``endpoint``; the others connect to it and listen themselves on a
loopback port chosen by the OS, so that Zenoh's gossip can mesh them (peers do not forward for
each other: without that local listener two connecting buses never hear one another).

Measured behaviour of the connection (eclipse-zenoh 1.10, see tests/hardware/test_can_zenoh.py):

* a connecting bus opened before the listener exists opens anyway (after ~0.5 s, the first
  failed attempt) and keeps retrying every 0.1-0.5 s; frames sent before the link is up are
  lost (a CAN bus with nobody on it), frames sent after it is up arrive;
* when the listening process dies, the connecting buses that meshed with each other keep
  talking directly; when the listener comes back on the same endpoint the connecting buses
  reconnect by themselves within the retry period (~0.5 s) and frames flow again.

Frames are handed from the Zenoh callback to a queue (no decoding, no Zenoh call, no blocking
there); decoding happens in ``recv``. Payloads that do not decode as a frame are counted
(``frames_malformed``), logged once per kind and dropped.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import queue
import re
import struct
import threading
import time
from typing import Any, Optional, Sequence

import can
from can.util import CAN_FD_DLC

log = logging.getLogger("swim_hardware.can_zenoh")

KEY_PREFIX = "swimcan"
WIRE_VERSION = 1
# version, flags, arbitration id, dlc; then the data bytes
_HEADER = struct.Struct("<BBIB")
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = (1 << i for i in range(6))
_KNOWN_FLAGS = _EXT | _RTR | _ERR | _FD | _BRS | _ESI
_CHANNEL_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[^/:\[\]]+):(?P<port>\d+)$")
# connecting peers retry quickly, so a bus reconnects soon after its listener comes back
_RETRY = "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}"


class WireError(ValueError):
    """A Zenoh payload that is not a valid CAN frame; ``kind`` says why."""

    def __init__(self, kind: str, msg: str) -> None:
        super().__init__(f"{kind}: {msg}")
        self.kind = kind


def is_loopback_host(host: str) -> bool:
    """True for localhost and loopback addresses (127.0.0.0/8, ::1), bracketed or not."""
    h = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if h.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def check_endpoint(endpoint: Any, *, allow_remote: bool = False, allow_port_zero: bool = False,
                   what: str = "endpoint") -> str:
    """Validate a ``tcp/HOST:PORT`` endpoint; loopback only unless ``allow_remote``."""
    if endpoint is None or endpoint == "":
        raise ValueError(f"swim_zenoh: {what} is required, e.g. endpoint='tcp/127.0.0.1:7450'")
    if not isinstance(endpoint, str):
        raise ValueError(f"swim_zenoh: {what} must be a string like 'tcp/127.0.0.1:7450', got {endpoint!r}")
    m = _ENDPOINT_RE.match(endpoint)
    if m is None:
        raise ValueError(f"swim_zenoh: {what} {endpoint!r} is not of the form 'tcp/HOST:PORT' "
                         "(e.g. 'tcp/127.0.0.1:7450')")
    if m["proto"] != "tcp":
        raise ValueError(f"swim_zenoh: {what} {endpoint!r}: only tcp endpoints are supported")
    port = int(m["port"])
    if port > 65535 or (port == 0 and not allow_port_zero):
        raise ValueError(f"swim_zenoh: {what} {endpoint!r}: port must be in 1..65535")
    if not allow_remote and not is_loopback_host(m["host"]):
        raise ValueError(f"swim_zenoh: {what} {endpoint!r} is not a loopback address (127.0.0.1, "
                         "localhost or [::1]); pass allow_remote=True to use the network")
    return endpoint


def resolve_endpoint(endpoint: str, run_endpoints: Sequence[str]) -> str:
    """The bus endpoint for a node: its ``endpoint`` param, else the run's hub (``node.zenoh_endpoints[0]``)."""
    if endpoint:
        return endpoint
    if not run_endpoints:
        raise ValueError("swim_zenoh: no endpoint given and the run has no Zenoh hub to connect to")
    return run_endpoints[0]


def encode_frame(msg: can.Message) -> bytes:
    """The wire form of a frame; raises ValueError for frames no CAN controller could send."""
    check_frame(msg)
    flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
             | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
    data = b"" if msg.is_remote_frame else bytes(msg.data or b"")
    return _HEADER.pack(WIRE_VERSION, flags, msg.arbitration_id, msg.dlc) + data


def check_frame(msg: can.Message) -> None:
    """Raise ValueError naming the problem if ``msg`` is not a valid CAN / CAN FD frame."""
    limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= msg.arbitration_id <= limit:
        raise ValueError(f"arbitration id 0x{msg.arbitration_id:X} does not fit a "
                         f"{'29' if msg.is_extended_id else '11'}-bit identifier")
    n = len(msg.data or b"")
    if msg.is_fd:
        if msg.is_remote_frame:
            raise ValueError("CAN FD has no remote frames")
        if n not in CAN_FD_DLC or msg.dlc != n:
            raise ValueError(f"CAN FD frame with {n} data bytes and dlc {msg.dlc} "
                             f"(valid lengths: {CAN_FD_DLC})")
    else:
        if msg.bitrate_switch or msg.error_state_indicator:
            raise ValueError("bitrate_switch / error_state_indicator need a CAN FD frame")
        if msg.is_remote_frame:
            if n or not 0 <= msg.dlc <= 8:
                raise ValueError(f"remote frame with {n} data bytes and dlc {msg.dlc} (needs no data, dlc 0..8)")
        elif n > 8 or msg.dlc != n:
            raise ValueError(f"classic CAN frame with {n} data bytes and dlc {msg.dlc} (needs dlc == len(data) <= 8)")


def decode_frame(payload: bytes, timestamp: float, channel: str, is_rx: bool = True) -> can.Message:
    """A frame from its wire form; raises WireError for anything malformed."""
    if len(payload) < _HEADER.size:
        raise WireError("short", f"{len(payload)} bytes, a frame needs at least {_HEADER.size}")
    version, flags, arb, dlc = _HEADER.unpack_from(payload)
    if version != WIRE_VERSION:
        raise WireError("version", f"wire version {version}, expected {WIRE_VERSION}")
    if flags & ~_KNOWN_FLAGS:
        raise WireError("flags", f"unknown flag bits 0x{flags & ~_KNOWN_FLAGS:02X}")
    msg = can.Message(timestamp=timestamp, arbitration_id=arb, is_extended_id=bool(flags & _EXT),
                      is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR),
                      is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                      error_state_indicator=bool(flags & _ESI), dlc=dlc,
                      data=payload[_HEADER.size:], channel=channel, is_rx=is_rx, check=False)
    try:
        check_frame(msg)
    except ValueError as exc:
        raise WireError("invalid", str(exc)) from None
    return msg


class ZenohCanBus(can.BusABC):
    """A CAN bus shared by processes on this machine (or, with ``allow_remote``, a network)."""

    def __init__(self, channel: Any = None, can_filters: Optional[can.typechecking.CanFilters] = None, *,
                 endpoint: Optional[str] = None, listen: bool = False, receive_own_messages: bool = False,
                 allow_remote: bool = False, local_listen: str = "tcp/127.0.0.1:0", fd: bool = False,
                 bitrate: Optional[int] = None, rx_queue_size: int = 0, **kwargs: Any) -> None:
        """Open the bus.

        ``endpoint``: where the listening bus listens and the others connect (required).
        ``listen``: this bus listens on ``endpoint`` (one per channel) instead of connecting.
        ``local_listen``: the endpoint a connecting bus listens on so that peers mesh (with
        ``allow_remote`` across hosts, give an address the other hosts can reach).
        ``bitrate``: recorded only (frames are not paced). ``rx_queue_size``: 0 = unbounded;
        when bounded, frames arriving to a full queue are dropped and counted.
        """
        if channel is None or str(channel) == "":
            raise ValueError("swim_zenoh: channel is required (e.g. channel='twin')")
        channel = str(channel)
        if not _CHANNEL_RE.match(channel):
            raise ValueError(f"swim_zenoh: channel {channel!r} may only contain letters, digits, '_', '.', '-'")
        check_endpoint(endpoint, allow_remote=allow_remote, allow_port_zero=bool(listen))
        if not listen:
            check_endpoint(local_listen, allow_remote=allow_remote, allow_port_zero=True, what="local_listen")
        if not isinstance(rx_queue_size, int) or rx_queue_size < 0:
            raise ValueError(f"swim_zenoh: rx_queue_size must be an int >= 0, got {rx_queue_size!r}")
        self.channel = channel
        self.endpoint: str = endpoint  # type: ignore[assignment]
        self.listening = bool(listen)
        self.bitrate = bitrate
        self.receive_own_messages = bool(receive_own_messages)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.channel_info = (f"swim_zenoh channel {channel!r} "
                             f"({'listening on' if listen else 'connected to'} {endpoint})")
        self._rx: queue.Queue = queue.Queue(maxsize=rx_queue_size)
        self._stats_lock = threading.Lock()
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_malformed = 0
        self.frames_overflowed = 0
        self._malformed_logged: set[str] = set()
        self._session = self._open_session([endpoint] if listen else [local_listen], [] if listen else [endpoint])
        import zenoh

        key = f"{KEY_PREFIX}/{channel}"
        try:
            self._pub = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME,
                express=True, reliability=zenoh.Reliability.RELIABLE, allowed_destination=zenoh.Locality.REMOTE)
            self._sub = self._session.declare_subscriber(key, self._on_sample, allowed_origin=zenoh.Locality.REMOTE)
            super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        except Exception:
            self._session.close()
            raise

    @staticmethod
    def _open_session(listen: list[str], connect: list[str]) -> Any:
        import zenoh

        c = zenoh.Config()
        c.insert_json5("mode", json.dumps("peer"))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps(listen))
        c.insert_json5("connect/endpoints", json.dumps(connect))
        c.insert_json5("connect/retry", _RETRY)
        try:
            return zenoh.open(c)
        except Exception as exc:
            where = f"listen on {listen[0]}" if not connect else f"connect to {connect[0]}"
            raise can.CanInitializationError(f"swim_zenoh: cannot {where}: {exc}") from exc

    # -------------------------------------------------------------- Zenoh callback: hand over only
    def _on_sample(self, sample: Any) -> None:
        self._enqueue((sample.payload.to_bytes(), time.time(), True))

    def _enqueue(self, item: Any) -> None:
        try:
            self._rx.put_nowait(item)
        except queue.Full:
            with self._stats_lock:
                self.frames_overflowed += 1

    # -------------------------------------------------------------- python-can API
    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        """Put ``msg`` on the bus (every other instance on the channel receives it)."""
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: the bus is shut down")
        if msg.is_fd and self._can_protocol is not can.CanProtocol.CAN_FD:
            raise can.CanOperationError(f"{self.channel_info}: CAN FD frame on a bus opened without fd=True")
        payload = encode_frame(msg)
        try:
            self._pub.put(payload)
        except Exception as exc:
            raise can.CanOperationError(f"{self.channel_info}: send failed: {exc}") from exc
        with self._stats_lock:
            self.frames_sent += 1
        if self.receive_own_messages:
            self._enqueue((payload, time.time(), False))

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._is_shutdown:
                raise can.CanOperationError(f"{self.channel_info}: the bus is shut down")
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                item = self._rx.get(timeout=left) if left is None or left > 0 else self._rx.get_nowait()
            except queue.Empty:
                return None, False
            if item is None:  # shutdown() wakes blocked readers
                continue
            payload, stamp, is_rx = item
            try:
                msg = decode_frame(payload, stamp, self.channel, is_rx=is_rx)
            except WireError as exc:
                self._malformed(exc)
                continue
            if is_rx:
                with self._stats_lock:
                    self.frames_received += 1
            return msg, False

    def _malformed(self, exc: WireError) -> None:
        with self._stats_lock:
            self.frames_malformed += 1
        if exc.kind not in self._malformed_logged:
            self._malformed_logged.add(exc.kind)
            log.warning("%s: dropping a payload that is not a CAN frame (%s); further ones of this "
                        "kind are counted, not logged", self.channel_info, exc)

    def stats(self) -> dict[str, int]:
        """Frame counters of this bus instance."""
        with self._stats_lock:
            return {"sent": self.frames_sent, "received": self.frames_received,
                    "malformed": self.frames_malformed, "overflowed": self.frames_overflowed}

    def shutdown(self) -> None:
        """Close the Zenoh session; later ``send``/``recv`` raise CanOperationError."""
        if self._is_shutdown:
            return
        super().shutdown()
        try:
            self._rx.put_nowait(None)
        except queue.Full:
            pass  # a full queue means no reader is blocked on it
        for entity in (getattr(self, "_sub", None), getattr(self, "_pub", None)):
            try:
                if entity is not None:
                    entity.undeclare()
            except Exception as exc:  # the session may already be gone
                log.debug("undeclare failed: %s", exc)
        try:
            self._session.close()
        except Exception as exc:
            log.debug("closing the Zenoh session failed: %s", exc)
