"""can_motor: the tendon motors over CAN (ODrive CANSimple 0.6.x), a thin loop over swim_hardware.

Same node on the rig (``interface: socketcan, channel: can0``) and on the twin (``swim_zenoh``).
Arms the axes, then on every ``tick`` sends the current torque to every axis (which also feeds
the ODrive watchdog) and publishes tendon lengths and the torques actually sent. Whatever ends
the run (STOP / Ctrl-C, SIGTERM, a failed commands source, a heartbeat loss, an axis error, an
exception) ends in zero torque and IDLE on every axis, then the bus is shut down.
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Array, Record, Text


@dataclass
class Params:
    interface: str = param("swim_zenoh", "python-can interface: swim_zenoh (twin), socketcan (rig), ...")
    channel: str = param("twin", "python-can channel (swim_zenoh channel name, or e.g. can0)")
    endpoint: str = param("", "swim_zenoh only: Zenoh endpoint of the bus; empty = this run's hub")
    bitrate: int = param(1000000, "CAN bitrate, bit/s", ge=10000, le=8000000)
    node_ids: list[int] = param(default_factory=lambda: [0, 1], help="ODrive node ids: left, right tendon")
    spool_radius: float = param(0.008, "spool radius, m", ge=1e-4)
    torque_min: float = param(0.0, "lowest torque sent, N m (0: tendons only pull)")
    torque_max: float = param(0.15, "highest torque sent, N m")
    home_lengths: list[float] = param(
        default_factory=lambda: [0.4025, 0.4025],
        help="tendon lengths (m) at the reset pose, where the axes are armed: default = the nominal SpiRob "
             "model's (0.40248 m, straight); measure them on the rig")
    heartbeat_timeout_s: float = param(0.5, "fault when an axis sends no heartbeat for this long, s", ge=0.05)
    arm_timeout_s: float = param(10.0, "time allowed for the axes to appear and confirm closed loop, s "
                                 "(the plant may come up after this node)", ge=0.1)
    play: int = param(0, "rows of each command_chunk to play (0 = all; 8 = first 8 of 15); sequences play whole", ge=0)
    on_empty: str = param("hold", "when nothing is left to play: hold the last torque, or zero", choices=("hold", "zero"))
    finish_when_done: bool = param(False, "return once a command_sequence has been played (after settle_s)")
    settle_s: float = param(0.5, "wait after a finished sequence before returning, s", ge=0.0)
    can_log: str = param("recordings/{run_id}-{node}-can.log",
                         "candump .log of all CAN traffic ({run_id}, {node} are filled in); empty = no log")


SPEC = NodeSpec(
    description="Drives the tendon motors (ODrive CANSimple over python-can): arms, plays torque commands "
                "at the tick rate with clamping, publishes tendon lengths, idles the motors on any stop.",
    params=Params,
    inputs={
        "tick": Port("control timer (10 Hz): each tick sends the current torque to every axis", timer=True),
        "commands": Port("torques (N, axes) N m, kind command_chunk or command_sequence; a new message "
                         "replaces what was not yet played", (Array,)),
    },
    outputs={
        "tendons": Port("tendon lengths (axes,) m, each tick", (Array,)),
        "executed": Port("torques actually sent this tick (axes,) N m", (Array,)),
        "state": Port("axis states, errors, heartbeat ages, CAN counters (~1 Hz and at the end)", (Record,)),
        "done": Port("a command sequence finished", (Text,)),
        "played": Port("the rows of a commands message ran out (direct deployment: time to query again)",
                       (Text,)),
    },
)

KINDS = ("command_chunk", "command_sequence")


def commands_rows(value: Array, n_axes: int, play: int) -> list[list[float]]:
    """The rows of a commands message to play; ValueError naming what is wrong with it."""
    import numpy as np

    if value.kind not in KINDS:
        raise ValueError(f"kind {value.kind!r} is not one of {list(KINDS)}")
    data = np.asarray(value.data)
    if data.ndim != 2 or data.shape[1] != n_axes or data.shape[0] == 0:
        raise ValueError(f"shape {tuple(data.shape)}, expected (N, {n_axes}) with N >= 1")
    if not np.issubdtype(data.dtype, np.number) or np.issubdtype(data.dtype, np.complexfloating):
        raise ValueError(f"dtype {data.dtype} is not real numeric")
    data = data.astype(np.float64)
    if not np.isfinite(data).all():
        bad = np.argwhere(~np.isfinite(data))[0]
        raise ValueError(f"row {bad[0]} column {bad[1]} is {data[tuple(bad)]}")
    if value.kind == "command_chunk" and play:
        data = data[:play]
    return data.tolist()


def log_path(template: str, run_id: str, node_id: str) -> str | None:
    if not template:
        return None
    try:
        return template.format(run_id=run_id, node=node_id)
    except (KeyError, IndexError, ValueError) as exc:
        raise ValueError(f"can_log {template!r}: only {{run_id}} and {{node}} may be filled in ({exc})") from None


def open_bus(params: Params, run_endpoints: list[str]):
    """The python-can bus the params describe (swim_zenoh gets an endpoint, the run's hub by default)."""
    import can

    kw = {"interface": params.interface, "channel": params.channel, "bitrate": params.bitrate}
    if params.interface == "swim_zenoh":
        from swim_hardware.can_zenoh import resolve_endpoint

        kw["endpoint"] = resolve_endpoint(params.endpoint, run_endpoints)
    elif params.endpoint:
        raise ValueError(f"endpoint is only for interface swim_zenoh, not {params.interface!r}")
    return can.Bus(**kw)


def run(node, params: Params) -> None:
    from swim_hardware.odrive.driver import DriverConfig, TorqueDriver

    n = len(params.node_ids)
    names = ["left", "right"] if n == 2 else [f"axis{i}" for i in range(n)]
    config = DriverConfig(node_ids=tuple(params.node_ids), home_lengths=tuple(params.home_lengths),
                          names=tuple(names), spool_radius=params.spool_radius, torque_min=params.torque_min,
                          torque_max=params.torque_max, heartbeat_timeout=params.heartbeat_timeout_s,
                          arm_timeout=params.arm_timeout_s)
    path = log_path(params.can_log, node.run_id, node.id)
    bus = open_bus(params, node.zenoh_endpoints)
    driver = None
    try:
        driver = TorqueDriver(bus, config, log_path=path, log_channel=params.channel)
        driver.arm()
        node.logger.info("armed nodes %s on %s; CAN log %s", params.node_ids, bus.channel_info, path or "off")
        _loop(node, params, driver, names)
    finally:
        try:
            if driver is not None:
                driver.idle()
                confirmed = driver.wait_idle(0.3)
                driver.close()  # no more frames: the counters below match the CAN log
                st = driver.status()
                c = st["can"]
                node.logger.info("motors idle (%s); CAN traffic: tx %d rx %d malformed %d",
                                 "confirmed by heartbeats" if confirmed else "NOT confirmed",
                                 c["tx"], c["rx"], c["malformed"])
                try:
                    node.send_output("state", Record(st, schema="can_motor_state"))
                except Exception as exc:  # the run may be closing down
                    node.logger.debug("final state not published: %s", exc)
        finally:
            bus.shutdown()


class Player:
    """What each tick sends: the rows of the latest commands message in turn, then hold or zero."""

    def __init__(self, n_axes: int, play: int, on_empty: str) -> None:
        import collections

        self.n, self.play, self.on_empty = n_axes, play, on_empty
        self.pending: collections.deque = collections.deque()
        self.current = [0.0] * n_axes
        self.kind: str | None = None
        self.played = 0
        self.source_closed = False

    def load(self, value: Array) -> None:
        """Replace whatever was not played yet; ValueError (nothing changes) for a malformed message."""
        rows = commands_rows(value, self.n, self.play)
        self.pending.clear()
        self.pending.extend(rows)
        self.kind = value.kind

    def next_row(self) -> tuple[list[float], bool]:
        """The torques for this tick, and whether they end a sequence (or the last commands)."""
        if self.pending:
            self.current = self.pending.popleft()
            self.played += 1
            return self.current, not self.pending and (self.kind == "command_sequence" or self.source_closed)
        if self.on_empty == "zero":
            self.current = [0.0] * self.n
        return self.current, False

    @property
    def emptied(self) -> bool:
        """Something was played and nothing is left: the last message's rows have run out."""
        return self.played > 0 and not self.pending


def _drop_queued_ticks(node) -> tuple[list, int]:
    """The events queued right now, without their ticks (returned in order), and how many ticks were dropped.

    Ticks queue up while the node is busy (arming, a loaded machine); played in a burst they would
    hold rows for a few ms each. Dropped, a row is held for a whole tick (the sequence runs late
    instead), and after arming the first row waits for a tick that is on time.
    """
    kept, dropped = [], 0
    ev = node.next(timeout=0)
    while ev is not None:
        if ev.type == "INPUT" and ev.id == "tick":
            dropped += 1
        else:
            kept.append(ev)
            if ev.type == "STOP":
                break
        ev = node.next(timeout=0)
    return kept, dropped


def _loop(node, params: Params, driver, names: list[str]) -> None:
    """Play commands at the tick rate until STOP, a finished sequence, or a fault (raised)."""
    import collections
    import time

    player = Player(driver.n, params.play, params.on_empty)
    first_row_at, rows_before = None, 0  # when the commands began to play (execution time)
    finish_at = None
    last_state = 0.0
    kept, coalesced = _drop_queued_ticks(node)  # the ticks that queued up while arming
    held = collections.deque(kept)  # events read ahead while dropping late ticks
    while True:
        ev = held.popleft() if held else node.next(timeout=0.05)
        driver.check()  # a lost heartbeat or an axis error ends the run with that reason
        now = time.monotonic()
        if finish_at is not None and now >= finish_at:
            node.logger.info("sequence played and settled; finishing")
            return
        if ev is None:
            continue
        if ev.type == "STOP":
            return
        if ev.type == "INPUT" and ev.id == "commands":
            try:
                player.load(ev.value)
            except ValueError as exc:
                node.logger.error("refusing commands message (not applied): %s", exc)
                continue
            finish_at = None
        elif ev.type == "INPUT" and ev.id == "tick":
            kept, dropped = _drop_queued_ticks(node)
            held.extend(kept)
            coalesced += dropped
            was_pending = bool(player.pending)
            if was_pending and first_row_at is None:
                first_row_at, rows_before = now, player.played
            row, finished = player.next_row()
            sent = driver.send_torques(row)
            node.send_output("executed", Array(sent, names=names, units="N m"))  # before "played": a query
            if was_pending and player.emptied:                                  # it triggers has this row
                node.send_output("played", Text(f"played the last row of a {player.kind}"))
            lengths = driver.tendon_lengths()
            if lengths is not None:
                node.send_output("tendons", Array(lengths, names=names, units="m"))
            if finished:
                n_rows = player.played - rows_before
                node.logger.info("executed %d commands in %.1f s (%s)", n_rows, now - first_row_at + 0.1, player.kind)
                node.send_output("done", Text(f"played a {player.kind} to its end: {n_rows} commands in "
                                              f"{now - first_row_at + 0.1:.1f} s"))
                if params.finish_when_done:
                    finish_at = now + params.settle_s
            if now - last_state >= 1.0:
                last_state = now
                node.send_output("state", Record({**driver.status(), "ticks_coalesced": coalesced},
                                                 schema="can_motor_state"))
        elif ev.type == "INPUT_CLOSED" and ev.id == "commands":
            player.source_closed = True
            if not player.pending and player.played and params.finish_when_done and finish_at is None:
                finish_at = now + params.settle_s
        elif ev.type == "UPSTREAM_FAILED":
            node.logger.error("commands source %s failed (%s): zero torque, idling the motors", ev.upstream, ev.value)
            return
        elif ev.type == "UPSTREAM_RESTARTED":
            node.logger.warning("commands source %s restarted: holding torque per on_empty=%s", ev.upstream,
                                params.on_empty)
