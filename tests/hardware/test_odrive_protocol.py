"""The CANSimple codec: DBC round trips, byte layouts against an independent struct oracle, malformed frames."""

from __future__ import annotations

import math
import struct

import can
import pytest

from swim_hardware.odrive import protocol as P
from swim_hardware.odrive.protocol import AxisError, AxisState, CanFrameError, ControlMode, InputMode

# cmd id, DBC length, sent by the ODrive (requestable by RTR)
EXPECTED = {
    "Heartbeat": (0x01, 8, True), "Estop": (0x02, 0, False), "Get_Error": (0x03, 8, True),
    "Set_Axis_State": (0x07, 8, False), "Get_Encoder_Estimates": (0x09, 8, True),
    "Set_Controller_Mode": (0x0B, 8, False), "Set_Input_Torque": (0x0E, 8, False), "Get_Iq": (0x14, 8, True),
    "Reboot": (0x16, 1, False), "Clear_Errors": (0x18, 1, False), "Get_Torques": (0x1C, 8, True),
}

# values for every signal (floats exactly representable in float32, ints inside their enums)
SAMPLE = {
    "Heartbeat": {"Axis_Error": 0x01000001, "Axis_State": 8, "Procedure_Result": 3, "Trajectory_Done_Flag": 1},
    "Estop": {},
    "Get_Error": {"Active_Errors": 0x02000000, "Disarm_Reason": 0x01000000},
    "Set_Axis_State": {"Axis_Requested_State": 8},
    "Get_Encoder_Estimates": {"Pos_Estimate": -3.25, "Vel_Estimate": 12.5},
    "Set_Controller_Mode": {"Control_Mode": 1, "Input_Mode": 1},
    "Set_Input_Torque": {"Input_Torque": 0.125},
    "Get_Iq": {"Iq_Setpoint": 1.5, "Iq_Measured": -0.75},
    "Reboot": {"Action": 0},
    "Clear_Errors": {"Identify": 1},
    "Get_Torques": {"Torque_Target": 0.0625, "Torque_Estimate": -0.03125},
}

# independent oracle: the byte layout of each message as ODrive's 0.6.x headers define it
ORACLE = {
    "Heartbeat": lambda s: struct.pack("<IBBB", s["Axis_Error"], s["Axis_State"], s["Procedure_Result"],
                                       s["Trajectory_Done_Flag"]) + b"\x00",
    "Estop": lambda s: b"",
    "Get_Error": lambda s: struct.pack("<II", s["Active_Errors"], s["Disarm_Reason"]),
    "Set_Axis_State": lambda s: struct.pack("<I", s["Axis_Requested_State"]) + bytes(4),
    "Get_Encoder_Estimates": lambda s: struct.pack("<ff", s["Pos_Estimate"], s["Vel_Estimate"]),
    "Set_Controller_Mode": lambda s: struct.pack("<II", s["Control_Mode"], s["Input_Mode"]),
    "Set_Input_Torque": lambda s: struct.pack("<f", s["Input_Torque"]) + bytes(4),
    "Get_Iq": lambda s: struct.pack("<ff", s["Iq_Setpoint"], s["Iq_Measured"]),
    "Reboot": lambda s: struct.pack("<B", s["Action"]),
    "Clear_Errors": lambda s: struct.pack("<B", s["Identify"]),
    "Get_Torques": lambda s: struct.pack("<ff", s["Torque_Target"], s["Torque_Estimate"]),
}


def _msg(arb: int, data: bytes = b"", **kw) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw)


def test_the_dbc_is_the_0_6_node_0_layout_with_every_message():
    db = P.database()
    assert {m.name: (m.frame_id, m.length, "ODrive" in m.senders) for m in db.messages} == EXPECTED
    assert "0.6.x" in P.DBC_PATH.read_text() and P.FIRMWARE == "0.6.x"
    # loaded with frame_id_mask=0x1F: any node's id finds the node-0 message
    assert db.get_message_by_frame_id(5 << 5 | 0x0E).name == "Set_Input_Torque"


@pytest.mark.parametrize("name", sorted(EXPECTED))
@pytest.mark.parametrize("node", [0, 1, 63])
def test_round_trip_of_every_message(name: str, node: int):
    cmd, length, _ = EXPECTED[name]
    msg = P.encode(node, name, **SAMPLE[name])
    assert msg.arbitration_id == node << 5 | cmd and not msg.is_extended_id and not msg.is_remote_frame
    assert msg.dlc == length == len(msg.data)
    assert bytes(msg.data) == ORACLE[name](SAMPLE[name])
    frame = P.decode(msg)
    assert frame == P.Frame(node, name, SAMPLE[name], request=False)


def test_known_heartbeat_bytes_and_little_endian_floats():
    # a 0.6.x heartbeat of node 1: error 0x80000001, CLOSED_LOOP_CONTROL, SUCCESS, trajectory done
    f = P.decode(_msg(0x021, bytes([0x01, 0x00, 0x00, 0x80, 0x08, 0x00, 0x01, 0x00])))
    assert (f.node_id, f.name) == (1, "Heartbeat")
    assert f.signals == {"Axis_Error": 0x80000001, "Axis_State": 8, "Procedure_Result": 0, "Trajectory_Done_Flag": 1}
    assert P.error_names(f.signals["Axis_Error"]) == ["INITIALIZING", "0x80000000"]
    t = P.encode(2, "Set_Input_Torque", Input_Torque=0.1)
    assert t.arbitration_id == 0x04E and bytes(t.data[:4]) == bytes.fromhex("cdcccc3d")
    assert P.decode(t).signals["Input_Torque"] == pytest.approx(0.1, rel=1e-7)
    assert isinstance(P.decode(P.encode(0, "Heartbeat", **SAMPLE["Heartbeat"])).signals["Axis_State"], int)


def test_requests_are_rtr_or_dlc0_frames():
    for name, (cmd, length, requestable) in EXPECTED.items():
        if not requestable:
            continue
        rtr = P.encode(3, name)
        assert rtr.is_remote_frame and rtr.arbitration_id == 3 << 5 | cmd and rtr.dlc == length and not rtr.data
        assert P.decode(rtr) == P.Frame(3, name, {}, request=True)
        assert P.decode(_msg(3 << 5 | cmd, b"")) == P.Frame(3, name, {}, request=True)  # DLC-0 data frame
    assert P.decode(P.encode(3, "Estop")) == P.Frame(3, "Estop", {}, request=False)  # Estop is a command


def test_shorter_frames_that_carry_every_signal_are_accepted():
    # ODrive's own python example sends Set_Axis_State as 4 bytes and reads 7-byte heartbeats
    assert P.decode(_msg(0x027, struct.pack("<I", 8))).signals == {"Axis_Requested_State": 8}
    assert P.decode(_msg(0x001, struct.pack("<IBBB", 0, 1, 0, 0))).signals["Axis_State"] == 1


@pytest.mark.parametrize("msg,kind", [
    (_msg(0x00C, bytes(8)), "unknown-id"),  # Set_Input_Pos: not part of this torque-only DBC
    (_msg(0x03F, bytes(8)), "unknown-id"),
    (_msg(0x027, b"\x08\x00\x00"), "wrong-length"),
    (_msg(0x001, bytes(2)), "wrong-length"),
    (_msg(0x00B, bytes(4)), "wrong-length"),
    (_msg(0x018, b""), "wrong-length"),  # 0.5.x-style Clear_Errors without Identify
    (_msg(0x00E, struct.pack("<f", math.nan) + bytes(4)), "bad-value"),
    (_msg(0x00E, struct.pack("<f", math.inf) + bytes(4)), "bad-value"),
    (_msg(0x029, struct.pack("<ff", 0.0, -math.inf)), "bad-value"),
    (_msg(0x027, struct.pack("<I", 5) + bytes(4)), "bad-value"),  # no AxisState 5
    (_msg(0x00B, struct.pack("<II", 1, 9)), "bad-value"),  # no InputMode 9
    (_msg(0x001, struct.pack("<IBBB", 0, 200, 0, 0) + b"\x00"), "bad-value"),
    (_msg(0x00E, is_remote_frame=True, dlc=8), "bad-rtr"),
    (_msg(0x00E, bytes(8), is_extended_id=True), "extended-id"),
    (_msg(0x00E, bytes(8), is_fd=True), "fd"),
    (_msg(0x00E, bytes(8), is_error_frame=True), "error-frame"),
])
def test_malformed_frames_raise_with_a_kind(msg: can.Message, kind: str):
    with pytest.raises(CanFrameError) as info:
        P.decode(msg)
    assert info.value.kind == kind and f"0x{msg.arbitration_id:03X}" in str(info.value)


def test_encode_refuses_bad_input_with_a_clear_error():
    cases = [
        (dict(node_id=0, message_name="Set_Input_Pos"), "unknown-name", "no CANSimple message 'Set_Input_Pos'"),
        (dict(node_id=64, message_name="Estop"), "bad-node", "0..63"),
        (dict(node_id=True, message_name="Estop"), "bad-node", "0..63"),
        (dict(node_id=0, message_name="Set_Input_Torque"), "bad-signals", "missing ['Input_Torque']"),
        (dict(node_id=0, message_name="Set_Input_Torque", Input_Torque=0.1, Torque=1), "bad-signals", "unknown ['Torque']"),
        (dict(node_id=0, message_name="Set_Input_Torque", Input_Torque=math.nan), "bad-value", "finite"),
        (dict(node_id=0, message_name="Set_Input_Torque", Input_Torque=1e40), "bad-value", "finite float32"),
        (dict(node_id=0, message_name="Set_Input_Torque", Input_Torque="0.1"), "bad-value", "finite"),
        (dict(node_id=0, message_name="Set_Axis_State", Axis_Requested_State=5), "bad-value", "AxisState"),
        (dict(node_id=0, message_name="Set_Axis_State", Axis_Requested_State=8.0), "bad-value", "must be an int"),
        (dict(node_id=0, message_name="Heartbeat", Axis_Error=-1, Axis_State=1, Procedure_Result=0,
              Trajectory_Done_Flag=0), "bad-value", "Heartbeat"),
    ]
    for kw, kind, text in cases:
        with pytest.raises(CanFrameError, match=".*") as info:
            P.encode(**kw)
        assert info.value.kind == kind, kw
        assert text in str(info.value), (kw, str(info.value))


def test_enums_and_error_bits_are_the_0_6_values():
    assert (AxisState.IDLE, AxisState.CLOSED_LOOP_CONTROL) == (1, 8)
    assert ControlMode.TORQUE_CONTROL == 1 and InputMode.PASSTHROUGH == 1
    assert AxisError.WATCHDOG_TIMER_EXPIRED == 0x1000000 and AxisError.ESTOP_REQUESTED == 0x2000000
    assert P.error_names(0x3000000) == ["WATCHDOG_TIMER_EXPIRED", "ESTOP_REQUESTED"]
    assert P.error_names(0) == [] and P.state_name(8) == "CLOSED_LOOP_CONTROL" and P.state_name(99) == "state 99"
