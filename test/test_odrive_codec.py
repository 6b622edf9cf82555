"""ODrive CAN Simple codec: frames built by hand from the documented byte layout (no encoder).

Every vector's bytes are written out with struct.pack from the layout table in the codec's
docstring (firmware 0.6 CAN Simple); decoding them must give the values, and encoding the
values must give the same id and bytes back.
"""

import math
import struct

import can
from numpy.testing import assert_allclose
import pytest

from srrc_ros.drives.odrive_can import codec
from srrc_ros.drives.odrive_can.codec import AxisScaling

# (node id, command id, payload bytes by hand, the message they carry)
VECTORS = [
    # Heartbeat: u32 axis_error, u8 axis_state, u8 procedure_result, u8 bit0 traj done, pad
    (3, 0x001, struct.pack('<I', 0x20) + bytes([8, 0, 1, 0]),
     codec.Heartbeat(axis_error=0x20, axis_state=8, procedure_result=0, trajectory_done=True)),
    (0, 0x001, struct.pack('<I', 0) + bytes([1, 3, 0, 0]),
     codec.Heartbeat(axis_error=0, axis_state=1, procedure_result=3, trajectory_done=False)),
    # Estop: no payload
    (1, 0x002, b'', codec.Estop()),
    # Get_Error: u32 active_errors, u32 disarm_reason
    (5, 0x003, struct.pack('<I', 0x1000000) + struct.pack('<I', 0x20),
     codec.GetError(active_errors=0x1000000, disarm_reason=0x20)),
    # Set_Axis_State: u32 requested state
    (0, 0x007, struct.pack('<I', 8), codec.SetAxisState(requested_state=8)),
    (63, 0x007, struct.pack('<I', 1), codec.SetAxisState(requested_state=1)),
    # Get_Encoder_Estimates: f32 pos [rev], f32 vel [rev/s] (values exact in float32)
    (1, 0x009, struct.pack('<f', 1.25) + struct.pack('<f', -3.5),
     codec.EncoderEstimates(pos_rev=1.25, vel_rev_s=-3.5)),
    # Set_Controller_Mode: u32 control mode (1 torque), u32 input mode (1 passthrough)
    (2, 0x00B, struct.pack('<I', 1) + struct.pack('<I', 1),
     codec.SetControllerMode(control_mode=1, input_mode=1)),
    # Set_Input_Torque: f32 [N m]
    (0, 0x00E, struct.pack('<f', -0.75), codec.SetInputTorque(torque=-0.75)),
    # Clear_Errors: u8 identify
    (4, 0x018, bytes([0]), codec.ClearErrors(identify=False)),
    (4, 0x018, bytes([1]), codec.ClearErrors(identify=True)),
    # Get_Torques: f32 target [N m], f32 estimate [N m]
    (1, 0x01C, struct.pack('<f', 0.5) + struct.pack('<f', 0.4375),
     codec.Torques(torque_target=0.5, torque_estimate=0.4375)),
]


@pytest.mark.parametrize('node_id, cmd, data, message', VECTORS,
                         ids=[f'{type(v[3]).__name__}-{i}' for i, v in enumerate(VECTORS)])
def test_vector_decodes_and_encodes_back(node_id, cmd, data, message):
    can_id = node_id << 5 | cmd
    frame = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
    assert codec.decode(frame) == (node_id, message)
    encoded = codec.encode(node_id, message)
    assert encoded.arbitration_id == can_id
    assert not encoded.is_extended_id and not encoded.is_remote_frame
    assert bytes(encoded.data) == data
    assert message.CMD == cmd


def test_every_message_has_a_vector():
    assert {type(v[3]) for v in VECTORS} == set(codec.MESSAGES.values())


def test_padded_payloads_decode_and_other_flag_bits_are_ignored():
    padded = struct.pack('<f', 2.0) + bytes(4)  # DLC 8 Set_Input_Torque
    frame = can.Message(arbitration_id=0x00E, data=padded, is_extended_id=False)
    assert codec.decode(frame) == (0, codec.SetInputTorque(2.0))
    beat = struct.pack('<I', 0) + bytes([8, 0, 0b1111_1110, 0])
    assert not codec.Heartbeat.unpack(beat).trajectory_done


def test_float32_rounding_is_the_only_loss():
    value = 0.1
    decoded = codec.SetInputTorque.unpack(codec.SetInputTorque(value).pack()).torque
    assert decoded == struct.unpack('<f', struct.pack('<f', value))[0]
    assert abs(decoded - value) <= abs(value) * 2.0 ** -24
    # The torque is not truncated to an integer (the official ROS node's int8 feed-forward).
    assert_allclose(decoded, value, rtol=1e-7)


def test_short_payloads_bad_ids_and_values_are_refused():
    with pytest.raises(codec.CodecError, match='Get_Encoder_Estimates needs 8'):
        codec.EncoderEstimates.unpack(bytes(4))
    with pytest.raises(codec.CodecError, match='node id'):
        codec.arbitration_id(64, codec.Command.HEARTBEAT)
    with pytest.raises(codec.CodecError, match='finite'):
        codec.SetInputTorque(math.nan).pack()
    with pytest.raises(codec.CodecError, match='extended'):
        codec.decode(can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=True))


def test_remote_request_and_unknown_command():
    request = codec.encode(1, codec.Request(codec.Command.GET_ERROR))
    assert request.is_remote_frame and request.arbitration_id == 0x023 and request.dlc == 8
    assert codec.decode(request) == (1, codec.Request(0x003))
    unknown = can.Message(arbitration_id=1 << 5 | 0x017, data=bytes(8), is_extended_id=False)
    assert codec.decode(unknown) == (1, None)


def test_frame_bits_formula():
    # 8 data bytes: 111 bits without stuffing, 135 with the worst case (one per 4 bits).
    assert codec.frame_bits(8, stuffing=False) == 111
    assert codec.frame_bits(8) == 135
    assert codec.frame_bits(4, stuffing=False) == 79
    assert codec.frame_bits(0) == 47 + 33 // 4


def test_error_names():
    assert codec.error_names(0) == 'NONE'
    assert codec.error_names(0x20 | 0x1000000) == 'DRV_FAULT|WATCHDOG_TIMER_EXPIRED'
    assert codec.error_names(0x80) == '0x80'


@pytest.mark.parametrize('gear, direction, sign', [(1.0, 1, 1), (3.5, -1, 1), (2.0, 1, -1),
                                                   (0.5, -1, -1)])
def test_axis_scaling(gear, direction, sign):
    scale = AxisScaling(gear, direction, sign)
    rev, rev_s, torque = 1.5, -2.25, 0.8
    assert_allclose(scale.position(rev), 2 * math.pi * rev * direction / gear)
    assert_allclose(scale.velocity(rev_s), 2 * math.pi * rev_s * direction / gear)
    assert_allclose(scale.effort(torque), sign * direction * gear * torque)
    assert_allclose(scale.drive_position(scale.position(rev)), rev)
    assert_allclose(scale.drive_velocity(scale.velocity(rev_s)), rev_s)
    assert_allclose(scale.drive_torque(scale.effort(torque)), torque)
    # Power is the same on both sides of the gear: torque x speed.
    omega = scale.velocity(rev_s)
    assert_allclose(sign * scale.effort(torque) * omega,
                    torque * 2 * math.pi * rev_s)


def test_axis_scaling_validation():
    with pytest.raises(ValueError, match='gear_ratio'):
        AxisScaling(0.0)
    with pytest.raises(ValueError, match='direction'):
        AxisScaling(1.0, 2)
