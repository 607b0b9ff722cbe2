"""ODrive CANSimple (firmware 0.6.x) frames to and from python-can messages, through cantools.

The layout lives in ``odrive_cansimple.dbc`` (a node-0 DBC, loaded with
``frame_id_mask=0x1F``): the arbitration id is ``node_id << 5 | cmd_id``, so the node of a frame
is ``arb_id >> 5`` and its message is ``arb_id & 0x1F``. Nothing here packs bytes by hand.

``decode`` is strict, because both the host driver and the twin's ODrive act on what it returns:
a frame that cannot be what it claims raises :class:`CanFrameError` with a ``kind``
(``unknown-id``, ``wrong-length``, ``bad-value``, ``bad-rtr``, ``extended-id``, ``fd``,
``error-frame``) so that callers can count and ignore malformed traffic per kind.

Lengths: frames are encoded at the DBC length (8 bytes, as the firmware sends), and decoded if
they carry every signal of their message (e.g. a 4-byte Set_Axis_State, as ODrive's own python
example sends, is accepted; a 3-byte one, or anything over 8 bytes, is ``wrong-length``).
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools

DBC_PATH = Path(__file__).with_name("odrive_cansimple.dbc")
FIRMWARE = "0.6.x"
CMD_BITS = 5
CMD_MASK = 0x1F
MAX_NODE_ID = 0x3F  # 11-bit ids: 6 bits of node id
FLOAT32_MAX = 3.4028234663852886e38


class AxisState(enum.IntEnum):
    """``ODrive.Axis.AxisState`` (0.6.x)."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14


class ControlMode(enum.IntEnum):
    """``ODrive.Controller.ControlMode``."""

    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    """``ODrive.Controller.InputMode``."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class ProcedureResult(enum.IntEnum):
    """``ODrive.ProcedureResult`` (0.6.x), reported in the heartbeat."""

    SUCCESS = 0
    BUSY = 1
    CANCELLED = 2
    DISARMED = 3
    NO_RESPONSE = 4
    POLE_PAIR_CPR_MISMATCH = 5
    PHASE_RESISTANCE_OUT_OF_RANGE = 6
    PHASE_INDUCTANCE_OUT_OF_RANGE = 7
    UNBALANCED_PHASES = 8
    INVALID_MOTOR_TYPE = 9
    ILLEGAL_HALL_STATE = 10
    TIMEOUT = 11
    HOMING_WITHOUT_ENDSTOP = 12
    INVALID_STATE = 13
    NOT_CALIBRATED = 14
    NOT_CONVERGING = 15


class AxisError(enum.IntFlag):
    """``ODrive.Error`` bits (0.6.x; 0.5.x numbered them differently, e.g. its watchdog was 0x800)."""

    NONE = 0
    INITIALIZING = 0x00000001
    SYSTEM_LEVEL = 0x00000002
    TIMING_ERROR = 0x00000004
    MISSING_ESTIMATE = 0x00000008
    BAD_CONFIG = 0x00000010
    DRV_FAULT = 0x00000020
    MISSING_INPUT = 0x00000040
    DC_BUS_OVER_VOLTAGE = 0x00000100
    DC_BUS_UNDER_VOLTAGE = 0x00000200
    DC_BUS_OVER_CURRENT = 0x00000400
    DC_BUS_OVER_REGEN_CURRENT = 0x00000800
    CURRENT_LIMIT_VIOLATION = 0x00001000
    MOTOR_OVER_TEMP = 0x00002000
    INVERTER_OVER_TEMP = 0x00004000
    VELOCITY_LIMIT_VIOLATION = 0x00008000
    POSITION_LIMIT_VIOLATION = 0x00010000
    WATCHDOG_TIMER_EXPIRED = 0x01000000
    ESTOP_REQUESTED = 0x02000000
    SPINOUT_DETECTED = 0x04000000
    BRAKE_RESISTOR_DISARMED = 0x08000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


def error_names(code: int) -> list[str]:
    """Names of the set bits of an Axis_Error (unknown bits as hex), for messages a person reads."""
    names = [e.name for e in AxisError if e.value and code & e.value]
    rest = code & ~sum(e.value for e in AxisError)
    if rest:
        names.append(f"0x{rest:X}")
    return names


def state_name(code: int) -> str:
    try:
        return AxisState(code).name
    except ValueError:
        return f"state {code}"


# signals whose integer value must be a member of an enum
_ENUM_SIGNALS: dict[str, type[enum.IntEnum]] = {
    "Axis_State": AxisState,
    "Axis_Requested_State": AxisState,
    "Procedure_Result": ProcedureResult,
    "Control_Mode": ControlMode,
    "Input_Mode": InputMode,
}


class CanFrameError(ValueError):
    """A frame that is not a valid CANSimple message; ``kind`` classifies it for counting."""

    def __init__(self, kind: str, msg: str, arbitration_id: int | None = None) -> None:
        where = f" (id 0x{arbitration_id:03X})" if arbitration_id is not None else ""
        super().__init__(f"{kind}: {msg}{where}")
        self.kind = kind
        self.arbitration_id = arbitration_id


@dataclass(frozen=True)
class Frame:
    """A decoded frame: ``request`` is True for an RTR / DLC-0 Get_* (then ``signals`` is empty)."""

    node_id: int
    name: str
    signals: dict[str, Any] = field(default_factory=dict)
    request: bool = False


@functools.lru_cache(maxsize=1)
def database() -> Any:
    """The node-0 CANSimple database (cached)."""
    return cantools.database.load_file(str(DBC_PATH), frame_id_mask=CMD_MASK)


def _message(name: str) -> Any:
    try:
        return database().get_message_by_name(name)
    except KeyError:
        known = ", ".join(m.name for m in database().messages)
        raise CanFrameError("unknown-name", f"no CANSimple message {name!r} (known: {known})") from None


def is_requestable(name: str) -> bool:
    """Messages the ODrive sends (Heartbeat, Get_*): a host asks for them with an RTR frame."""
    return "ODrive" in (_message(name).senders or [])


def cmd_id(name: str) -> int:
    return int(_message(name).frame_id)


def arbitration_id(node_id: int, name: str) -> int:
    """``node_id << 5 | cmd_id``."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= MAX_NODE_ID:
        raise CanFrameError("bad-node", f"node id must be an int in 0..{MAX_NODE_ID}, got {node_id!r}")
    return node_id << CMD_BITS | cmd_id(name)


def min_length(message: Any) -> int:
    """Bytes a frame must have to carry every signal of ``message`` (little-endian layout)."""
    return max(((s.start + s.length + 7) // 8 for s in message.signals), default=0)


def encode(node_id: int, message_name: str, **signals: Any) -> can.Message:
    """A frame for ``message_name`` on ``node_id``; a Get_*/Heartbeat without signals is an RTR request."""
    msg_def = _message(message_name)
    arb = arbitration_id(node_id, message_name)
    if not signals and msg_def.signals and is_requestable(message_name):
        return can.Message(arbitration_id=arb, is_extended_id=False, is_remote_frame=True, dlc=msg_def.length)
    names = {s.name for s in msg_def.signals}
    missing, extra = names - set(signals), set(signals) - names
    if missing or extra:
        raise CanFrameError("bad-signals", f"{message_name} takes signals {sorted(names)}; "
                            f"missing {sorted(missing)}, unknown {sorted(extra)}", arb)
    for s in msg_def.signals:
        _check_value(message_name, s, signals[s.name], arb)
    try:
        data = msg_def.encode(signals, strict=True)
    except (cantools.database.EncodeError, ValueError, TypeError, OverflowError) as exc:
        raise CanFrameError("bad-value", f"{message_name}: {exc}", arb) from None
    return can.Message(arbitration_id=arb, is_extended_id=False, data=data)


def _check_value(message_name: str, sig: Any, value: Any, arb: int) -> None:
    if sig.is_float:
        if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                or abs(value) > FLOAT32_MAX):
            raise CanFrameError("bad-value", f"{message_name}.{sig.name} must be a finite float32, got {value!r}", arb)
        return
    if isinstance(value, bool) and sig.length != 1:
        raise CanFrameError("bad-value", f"{message_name}.{sig.name} must be an int, got {value!r}", arb)
    if not isinstance(value, int):
        raise CanFrameError("bad-value", f"{message_name}.{sig.name} must be an int, got {value!r}", arb)
    enum_cls = _ENUM_SIGNALS.get(sig.name)
    if enum_cls is not None and value not in enum_cls._value2member_map_:
        raise CanFrameError("bad-value", f"{message_name}.{sig.name}={value} is not a {enum_cls.__name__} value", arb)


def decode(msg: can.Message) -> Frame:
    """The CANSimple meaning of ``msg``; raises CanFrameError (with ``kind``) for malformed frames."""
    arb = msg.arbitration_id
    if msg.is_error_frame:
        raise CanFrameError("error-frame", "a CAN error frame", arb)
    if msg.is_fd:
        raise CanFrameError("fd", "CANSimple uses classic CAN frames, not CAN FD", arb)
    if msg.is_extended_id:
        raise CanFrameError("extended-id", "29-bit id; this codec speaks the 11-bit CANSimple ids", arb)
    try:
        msg_def = database().get_message_by_frame_id(arb & CMD_MASK)
    except KeyError:
        raise CanFrameError("unknown-id", f"cmd id 0x{arb & CMD_MASK:02X} is not a known CANSimple message", arb) from None
    node, name = arb >> CMD_BITS, msg_def.name
    data = bytes(msg.data or b"")
    requestable = "ODrive" in (msg_def.senders or [])
    if msg.is_remote_frame:
        if not requestable:
            raise CanFrameError("bad-rtr", f"remote frame for {name}, which is a command, not a Get_*", arb)
        return Frame(node, name, {}, request=True)
    if requestable and not data:
        return Frame(node, name, {}, request=True)
    need = min_length(msg_def)
    if len(data) < need or len(data) > 8:
        raise CanFrameError("wrong-length", f"{name} with {len(data)} data bytes (needs {need}..8)", arb)
    try:
        values = msg_def.decode(data, decode_choices=False, allow_truncated=True)
    except (cantools.database.DecodeError, ValueError) as exc:
        raise CanFrameError("wrong-length", f"{name}: {exc}", arb) from None
    for s in msg_def.signals:
        v = values[s.name]
        if s.is_float and not math.isfinite(v):
            raise CanFrameError("bad-value", f"{name}.{s.name} is {v}", arb)
        enum_cls = _ENUM_SIGNALS.get(s.name)
        if enum_cls is not None and v not in enum_cls._value2member_map_:
            raise CanFrameError("bad-value", f"{name}.{s.name}={v} is not a {enum_cls.__name__} value", arb)
    return Frame(node, name, dict(values))
