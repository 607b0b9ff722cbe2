"""The swim_zenoh python-can interface: real Zenoh sessions, real processes, real frames."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import can
import pytest

from swim_flow.transport import free_port
from swim_hardware import can_zenoh
from swim_hardware.can_zenoh import ZenohCanBus, check_endpoint, resolve_endpoint

pytestmark = pytest.mark.timeout(60)

FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "dlc", "is_fd",
          "bitrate_switch", "error_state_indicator")

# one of every kind of frame a controller can put on a bus
FRAMES = [
    can.Message(arbitration_id=0x001, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02", is_extended_id=True),
    can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=6, is_extended_id=False),
    can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8), is_extended_id=False),
    can.Message(arbitration_id=0x321, is_fd=True, bitrate_switch=True, data=bytes(range(64)), is_extended_id=False),
    can.Message(arbitration_id=0x321, is_fd=True, error_state_indicator=True, data=bytes(12), is_extended_id=False),
]

# a listening bus in another process: beacons 0x555 until it hears from us, echoes every other frame
ECHO = textwrap.dedent("""
    import sys, time, can
    bus = can.Bus(interface="swim_zenoh", channel=sys.argv[1], endpoint=sys.argv[2], listen=True, fd=True)
    print("ready", flush=True)
    heard = False
    while True:
        if not heard:
            bus.send(can.Message(arbitration_id=0x555, data=b"beacon", is_extended_id=False))
        msg = bus.recv(0.02)
        if msg is None:
            continue
        if msg.arbitration_id == 0x555 and not msg.is_extended_id:
            print("own beacon came back", flush=True)
        heard = True
        bus.send(msg)
""")


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _spawn_echo(channel: str, endpoint: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", ECHO, channel, endpoint], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.strip() == "ready", f"echo process did not start: {line!r} {p.stderr.read() if p.poll() else ''}"
    return p


def _wait_for(bus: can.BusABC, pred, timeout: float) -> can.Message | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None and pred(msg):
            return msg
    return None


def _same(a: can.Message, b: can.Message) -> None:
    for f in FIELDS:
        assert getattr(a, f) == getattr(b, f), f"{f}: sent {getattr(a, f)!r}, got {getattr(b, f)!r}"
    assert bytes(a.data) == bytes(b.data)


@pytest.fixture
def buses():
    opened: list[ZenohCanBus] = []

    def make(**kw) -> ZenohCanBus:
        b = ZenohCanBus(**kw)
        opened.append(b)
        return b

    yield make
    for b in opened:
        b.shutdown()


def test_frames_cross_processes_and_survive_a_listener_restart():
    """A bus opened before its listener hears it once it appears, frames keep every field, and
    after the listening process is SIGKILLed and restarted the bus reconnects by itself."""
    ch, ep = "xproc", _endpoint()
    bus = ZenohCanBus(channel=ch, endpoint=ep, fd=True)  # before any listener exists
    child = None
    try:
        child = _spawn_echo(ch, ep)
        t0 = time.monotonic()
        assert _wait_for(bus, lambda m: m.arbitration_id == 0x555, 10.0) is not None, "no frame from the listener"
        first = time.monotonic() - t0
        for f in FRAMES:
            t_send = time.time()
            bus.send(f)
            echo = _wait_for(bus, lambda m: m.arbitration_id == f.arbitration_id and m.is_fd == f.is_fd
                             and m.error_state_indicator == f.error_state_indicator, 5.0)
            assert echo is not None, f"no echo of {f}"
            _same(f, echo)
            assert t_send <= echo.timestamp <= time.time()  # stamped on reception, by the receiver
            assert echo.is_rx and echo.channel == ch

        child.send_signal(signal.SIGKILL)
        child.wait(5)
        time.sleep(0.3)
        bus.send(FRAMES[1])  # nobody listens: lost, like a frame on an empty bus; never an error
        child = _spawn_echo(ch, ep)
        t0 = time.monotonic()
        assert _wait_for(bus, lambda m: m.arbitration_id == 0x555, 10.0) is not None, "no reconnect"
        again = time.monotonic() - t0
        bus.send(FRAMES[2])
        echo = _wait_for(bus, lambda m: m.arbitration_id == FRAMES[2].arbitration_id, 5.0)
        assert echo is not None
        _same(FRAMES[2], echo)
        print(f"first frame {first:.2f} s after the listener started; {again:.2f} s after its restart")
        assert again < 5.0
    finally:
        if child is not None:
            child.kill()
            out = child.communicate(timeout=5)[0]
            assert "own beacon came back" not in out
        bus.shutdown()


def test_a_frame_reaches_every_other_bus_but_not_the_sender(buses):
    ep = _endpoint()
    a = buses(channel="c1", endpoint=ep, listen=True)
    b = buses(channel="c1", endpoint=ep)
    c = buses(channel="c1", endpoint=ep)
    own = buses(channel="c1", endpoint=ep, receive_own_messages=True)
    other = buses(channel="c2", endpoint=ep)
    time.sleep(0.3)  # let the connecting peers mesh (gossip) with each other
    msg = can.Message(arbitration_id=0x0E, data=b"\x01\x02\x03\x04", is_extended_id=False)
    b.send(msg)
    for rx in (a, c, own):
        got = rx.recv(2.0)
        assert got is not None, f"{rx.channel_info} got nothing"
        _same(msg, got)
    assert b.recv(0.3) is None, "the sender received its own frame"
    assert other.recv(0.1) is None, "a frame crossed to another channel"
    own.send(msg)
    echo = own.recv(1.0)
    assert echo is not None and echo.is_rx is False  # its own frame, marked as transmitted
    _same(msg, echo)
    assert b.recv(1.0) is not None and a.recv(1.0) is not None
    assert b.stats()["sent"] == 1 and a.stats()["received"] == 2


def test_software_filters(buses):
    ep = _endpoint()
    rx = buses(channel="f", endpoint=ep, listen=True, can_filters=[{"can_id": 0x020, "can_mask": 0x7E0}])
    tx = buses(channel="f", endpoint=ep)
    time.sleep(0.2)
    for arb in (0x021, 0x041, 0x03F):
        tx.send(can.Message(arbitration_id=arb, data=b"\x00", is_extended_id=False))
    got = [rx.recv(1.0), rx.recv(1.0), rx.recv(0.3)]
    assert [m.arbitration_id for m in got if m is not None] == [0x021, 0x03F]
    assert rx.stats()["received"] == 3  # the filtered one was received, then dropped by the filter


def test_endpoints_are_explicit_and_loopback_only():
    for bad in ("tcp/192.168.1.10:7450", "tcp/0.0.0.0:7450", "tcp/example.com:7450", "tcp/[::]:7450"):
        with pytest.raises(ValueError, match="not a loopback address"):
            ZenohCanBus(channel="x", endpoint=bad)
        assert check_endpoint(bad, allow_remote=True) == bad
    with pytest.raises(ValueError, match="endpoint is required"):
        ZenohCanBus(channel="x")
    with pytest.raises(ValueError, match="endpoint is required"):
        can.Bus(interface="swim_zenoh", channel="x")
    with pytest.raises(ValueError, match="not of the form"):
        ZenohCanBus(channel="x", endpoint="127.0.0.1:7450")
    with pytest.raises(ValueError, match="only tcp"):
        ZenohCanBus(channel="x", endpoint="udp/127.0.0.1:7450")
    with pytest.raises(ValueError, match="port must be"):
        ZenohCanBus(channel="x", endpoint="tcp/127.0.0.1:0")  # a connecting bus needs a real port
    with pytest.raises(ValueError, match="channel is required"):
        ZenohCanBus(endpoint="tcp/127.0.0.1:7450")
    with pytest.raises(ValueError, match="may only contain"):
        ZenohCanBus(channel="a/b", endpoint="tcp/127.0.0.1:7450")
    with pytest.raises(ValueError, match="local_listen"):
        ZenohCanBus(channel="x", endpoint="tcp/127.0.0.1:7450", local_listen="tcp/0.0.0.0:0")
    for ok in ("tcp/127.0.0.1:7450", "tcp/localhost:7450", "tcp/[::1]:7450", "tcp/127.0.0.2:1"):
        assert check_endpoint(ok) == ok
    assert resolve_endpoint("", ["tcp/127.0.0.1:9"]) == "tcp/127.0.0.1:9"
    assert resolve_endpoint("tcp/127.0.0.1:8", ["tcp/127.0.0.1:9"]) == "tcp/127.0.0.1:8"
    with pytest.raises(ValueError, match="no endpoint"):
        resolve_endpoint("", [])


def _my_udp_sockets() -> set[str]:
    """Inodes of UDP sockets this process holds (multicast scouting would open two)."""
    udp = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        for line in open(table).read().splitlines()[1:]:
            udp.add(line.split()[9])
    mine = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            mine.add(target[8:-1])
    return mine & udp


def test_no_multicast_and_no_udp_at_all(buses):
    before = _my_udp_sockets()
    ep = _endpoint()
    buses(channel="m", endpoint=ep, listen=True)
    buses(channel="m", endpoint=ep)
    time.sleep(0.2)
    assert _my_udp_sockets() - before == set(), "the bus opened UDP sockets (multicast scouting?)"
    assert "udp_multicast" not in open(can_zenoh.__file__).read()


def test_second_listener_on_the_same_endpoint_is_a_clear_error(buses):
    ep = _endpoint()
    buses(channel="p", endpoint=ep, listen=True)
    with pytest.raises(can.CanInitializationError, match=f"cannot listen on {ep}"):
        ZenohCanBus(channel="p", endpoint=ep, listen=True)


def test_undecodable_payloads_are_counted_and_dropped(buses, caplog):
    import zenoh

    ep = _endpoint()
    rx = buses(channel="junk", endpoint=ep, listen=True)
    session = zenoh.open(_raw_config(ep))  # a foreign publisher on the channel's key
    try:
        time.sleep(0.2)
        good = can.Message(arbitration_id=0x10, data=b"\x05", is_extended_id=False)
        junk = [b"", b"\x01\x00", b"\x02" + bytes(8),  # short, wrong version
                can_zenoh.encode_frame(good)[:1] + b"\x80" + can_zenoh.encode_frame(good)[2:],  # unknown flag
                can_zenoh.encode_frame(good) + bytes(8),  # dlc says 1, 9 data bytes
                bytes([1, 0]) + (0x800).to_bytes(4, "little") + b"\x00"]  # 12-bit id on an 11-bit frame
        for payload in junk:
            session.put("swimcan/junk", payload)
        session.put("swimcan/junk", can_zenoh.encode_frame(good))
        with caplog.at_level("WARNING", logger="swim_hardware.can_zenoh"):
            got = rx.recv(2.0)
        assert got is not None and got.arbitration_id == 0x10
        assert rx.stats()["malformed"] == len(junk) and rx.stats()["received"] == 1
        warned = [r for r in caplog.records if "not a CAN frame" in r.getMessage()]
        assert 1 <= len(warned) < len(junk)  # once per kind, not once per payload
    finally:
        session.close()


def _raw_config(endpoint: str):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return c


def test_invalid_frames_are_refused_on_send(buses):
    ep = _endpoint()
    bus = buses(channel="v", endpoint=ep, listen=True)
    with pytest.raises(ValueError, match="11-bit"):
        bus.send(can.Message(arbitration_id=0x800, is_extended_id=False, data=b""))
    with pytest.raises(ValueError, match="dlc"):
        bus.send(can.Message(arbitration_id=0x1, is_extended_id=False, data=bytes(9), check=False))
    with pytest.raises(can.CanOperationError, match="fd=True"):
        bus.send(can.Message(arbitration_id=0x1, is_extended_id=False, is_fd=True, data=bytes(12)))
    assert bus.stats()["sent"] == 0


def test_shutdown_closes_and_wakes_a_blocked_reader():
    bus = ZenohCanBus(channel="s", endpoint=_endpoint(), listen=True)
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            bus.recv(None)
        except can.CanOperationError as exc:
            errors.append(exc)

    t = threading.Thread(target=reader)
    t.start()
    time.sleep(0.1)
    bus.shutdown()
    t.join(2.0)
    assert not t.is_alive() and errors and "shut down" in str(errors[0])
    bus.shutdown()  # idempotent
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))
