"""srrc_ros.wire against rclpy's own CDR serializer and deserializer: the independent reference."""

import math
import random
import struct

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from srrc_ros.wire import decode, encode_diagnostic_array, FIELDS, JointStateLayout, single_value

LAYOUTS = [
    (('motor',), ('effort',)),
    (('motor',), ('velocity',)),
    (('motor', 'load'), FIELDS),
    (('a', 'bb', 'ccc'), ('position', 'effort')),
    (('joint_with_a_longer_name',), ('position', 'velocity')),
    ((), ()),
]


def values_for(names, fields, scale=1.0):
    """One value per field: a float for one joint, else one per joint."""
    if len(names) == 1:
        return [scale * (i + 1.25) for i in range(len(fields))]
    return [[scale * (10 * i + j - 3.5) for j in range(len(names))] for i in range(len(fields))]


def typed(stamp_ns, names, fields, values, frame_id=''):
    """The same message as an rclpy JointState."""
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    for field, value in zip(fields, values):
        setattr(msg, field, value if isinstance(value, list) else [value])
    return msg


@pytest.mark.parametrize('names,fields', LAYOUTS)
def test_encoded_bytes_deserialize_in_rclpy(names, fields):
    layout = JointStateLayout(names, fields)
    values = values_for(names, fields)
    stamp = 1_234 * 1_000_000_000 + 567_890_123
    data = layout.encode(stamp, *values)
    assert deserialize_message(data, JointState) == typed(stamp, names, fields, values)
    # rmw_fastrtps sizes a message at least this large; ours has no spare bytes
    assert len(data) <= len(serialize_message(typed(stamp, names, fields, values)))


@pytest.mark.parametrize('names,fields', LAYOUTS)
@pytest.mark.parametrize('frame_id', ['', 'x', 'base_link'])
def test_rclpy_bytes_decode(names, fields, frame_id):
    values = values_for(names, fields, scale=-0.5)
    msg = typed(-7 * 1_000_000_000 + 5, names, fields, values, frame_id)
    sample = decode(serialize_message(msg))
    assert sample.stamp_ns == -7 * 1_000_000_000 + 5
    assert sample.frame_id == frame_id
    assert sample.name == tuple(names)
    for field in FIELDS:
        assert sample._asdict()[field] == tuple(getattr(msg, field))
    # the layout's fast path is exact or falls back (rclpy leaves padding uninitialized)
    assert JointStateLayout(names, fields).decode(serialize_message(msg)) == sample


def test_layout_fast_path_and_fallback_agree_with_the_general_decoder():
    layout = JointStateLayout(('motor', 'load'), FIELDS)
    data = layout.encode(42, (1.0, 2.0), (3.0, math.inf), (-0.0, 1e300))
    assert layout.decode(data) == decode(data)
    other = JointStateLayout(('load', 'motor'), FIELDS).encode(42, (1.0, 2.0), (3.0, 4.0),
                                                               (5.0, 6.0))
    assert layout.decode(other).name == ('load', 'motor')
    one = JointStateLayout(('motor',), ('effort',)).encode(43, 9.0)
    assert layout.decode(one) == decode(one)
    assert layout.decode(one).effort == (9.0,)


def test_malformed_bytes_raise_value_error():
    data = JointStateLayout(('motor',), ('effort',)).encode(1, 2.0)
    with pytest.raises(ValueError, match='little-endian'):
        decode(b'\x00\x00' + data[2:])
    with pytest.raises(ValueError, match='truncated'):
        decode(data[:-5])
    with pytest.raises(ValueError, match='truncated'):
        JointStateLayout(('motor',), ('effort',)).decode(data[:20])
    with pytest.raises(ValueError, match='no field'):
        JointStateLayout(('motor',), ('torque',))


def test_single_value_names_the_problem():
    sample = decode(JointStateLayout(('motor', 'load'), ('velocity',)).encode(
        1, (1.5, math.nan)))
    assert single_value(sample, 'motor', 'velocity') == 1.5
    with pytest.raises(ValueError, match="lack 'x'"):
        single_value(sample, 'x', 'velocity')
    with pytest.raises(ValueError, match="effort has no entry for 'motor'"):
        single_value(sample, 'motor', 'effort')
    with pytest.raises(ValueError, match='not finite'):
        single_value(sample, 'load', 'velocity')


def test_stamps_round_trip_over_the_int32_second_range():
    layout = JointStateLayout(('motor',), ('effort',))
    for stamp in (0, 1, 999_999_999, 1_000_000_000, 2**31 * 1_000_000_000 - 1,
                  -2**31 * 1_000_000_000):
        assert decode(layout.encode(stamp, 0.0)).stamp_ns == stamp
    with pytest.raises(struct.error):
        layout.encode(2**31 * 1_000_000_000, 0.0)


@pytest.mark.parametrize('seed', range(4))
def test_diagnostic_arrays_as_bytes_read_back_in_rclpy(seed):
    # rclpy's deserializer is the independent reading; texts of every length mod 4 (the
    # alignment), empty ones, non-ASCII ones, no values and many.
    rng = random.Random(seed)

    def text():
        return ''.join(rng.choice('aZ9 :/_.µ€') for _ in range(rng.randrange(0, 9)))

    statuses = [(rng.randrange(4), text(), text(), text(),
                 [(text(), text()) for _ in range(rng.choice((0, 1, 3, 29)))])
                for _ in range(rng.randrange(0, 4))]
    stamp_ns = rng.randrange(0, 2**31) * 10**9 + rng.randrange(10**9)
    data = encode_diagnostic_array(stamp_ns, statuses)
    message = deserialize_message(data, DiagnosticArray)
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == divmod(stamp_ns, 10**9)
    assert message.header.frame_id == ''
    assert [(ord(s.level), s.name, s.message, s.hardware_id,
             [(v.key, v.value) for v in s.values]) for s in message.status] == statuses
    # The same layout as rmw's own bytes (which leave their padding uninitialized).
    assert len(data) == len(serialize_message(message))
