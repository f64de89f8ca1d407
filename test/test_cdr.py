"""The hot path's CDR codec against rclpy's own serialization, both ways. rclpy leaves the
alignment padding of a payload uninitialised and sizes it by the worst case, so the bytes are
compared at every position that carries data (the padding is masked) and by round trips."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

pytest.importorskip('rclpy')

from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from quad_rl import cdr  # noqa: E402
from quad_rl.ros.protocol import REWARD_NAMES, ROTOR_NAMES  # noqa: E402

NAN, INF = float('nan'), float('inf')
STAMP_NS = 1_234 * 1_000_000_000 + 567_890_123


def same_data(enc, ours: bytes, theirs: bytes) -> None:
    """Equal at every byte that carries data; rclpy sizes its buffer by the worst case."""
    assert 0 <= len(theirs) - len(ours) <= cdr.TAIL_SLACK, (len(ours), len(theirs))
    diff = [i for i in range(len(ours)) if ours[i] != theirs[i] and i not in enc.padding]
    assert not diff, f'bytes differ at {diff[:10]}'


def joint_state(names, field, values, frame_id='', stamp_ns=STAMP_NS) -> JointState:
    msg = JointState(name=list(names))
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    setattr(msg, field, list(values))
    return msg


def odometry(pose, twist, frame_id='world', child='base_link', stamp_ns=STAMP_NS) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = frame_id, child
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = pose
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    v.x, v.y, v.z, w.x, w.y, w.z = twist
    return msg


def identical(a: float, b: float) -> bool:
    """Equal to the bit: NaN equals NaN, -0.0 differs from 0.0."""
    return struct.pack('<d', a) == struct.pack('<d', b)


JOINT_CASES = [
    ('rotor command', ROTOR_NAMES, 'velocity', [2200.5, -0.0, NAN, INF], ''),
    ('reward record', REWARD_NAMES, 'position', [1.5 * i - 3 for i in range(12)], ''),
    ('no values, long frame', ['a'], 'effort', [], 'f' * 101),
    ('no names', [], 'position', [-INF, 1e-310], 'world'),
]


@pytest.mark.parametrize('label, names, field, values, frame_id', JOINT_CASES,
                         ids=[c[0] for c in JOINT_CASES])
def test_joint_state_bytes_match_rclpy_both_ways(label, names, field, values, frame_id):
    enc = cdr.JointStateEncoder(names, field, len(values), frame_id)
    ours = enc.encode(STAMP_NS, values)
    theirs = serialize_message(joint_state(names, field, values, frame_id))
    same_data(enc, ours, theirs)
    back = deserialize_message(ours, JointState)
    assert list(back.name) == list(names) and back.header.frame_id == frame_id
    assert back.header.stamp.sec * 1_000_000_000 + back.header.stamp.nanosec == STAMP_NS
    assert all(identical(a, b) for a, b in zip(getattr(back, field), values))
    stamp, frame, got_names, *fields = cdr.decode_joint_state(theirs)
    assert (stamp, frame, got_names) == (STAMP_NS, frame_id, list(names))
    got = dict(zip(('position', 'velocity', 'effort'), fields))
    assert len(got[field]) == len(values)
    assert all(identical(a, b) for a, b in zip(got[field], values))
    assert all(not got[f] for f in got if f != field)


@pytest.mark.parametrize('frame_id, child', [('world', 'base_link'), ('', ''),
                                             ('map' * 40, 'quad_0/base_link')])
def test_odometry_bytes_match_rclpy_both_ways(frame_id, child):
    pose = (1.0, -2.0, NAN, 0.0, -0.0, math.sqrt(0.5), math.sqrt(0.5))
    twist = (INF, -INF, 1e-320, 3.0, -4.5, 6.25)
    enc = cdr.OdometryEncoder(frame_id, child)
    ours = enc.encode(STAMP_NS, pose, twist)
    theirs = serialize_message(odometry(pose, twist, frame_id, child))
    same_data(enc, ours, theirs)
    back = deserialize_message(ours, Odometry)
    assert (back.header.frame_id, back.child_frame_id) == (frame_id, child)
    p, o = back.pose.pose.position, back.pose.pose.orientation
    assert all(identical(a, b) for a, b in zip((p.x, p.y, p.z, o.x, o.y, o.z, o.w), pose))
    assert not any(back.pose.covariance) and not any(back.twist.covariance)
    stamp, frame, got_child, got_pose, got_twist = cdr.decode_odometry(theirs)
    assert (stamp, frame, got_child) == (STAMP_NS, frame_id, child)
    assert all(identical(a, b) for a, b in zip(got_pose + got_twist, pose + twist))


def test_the_stamp_is_split_into_seconds_and_nanoseconds():
    enc = cdr.JointStateEncoder(ROTOR_NAMES, 'velocity', 4)
    for ns in (0, 1, 999_999_999, 1_000_000_000, 2**31 * 1_000_000_000 - 1):
        back = deserialize_message(enc.encode(ns, [0.0] * 4), JointState)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(ns, 1_000_000_000)


@pytest.mark.parametrize('damage', ['empty', 'header only', 'truncated', 'cut string',
                                    'big endian', 'too long', 'count past the end'])
@pytest.mark.parametrize('kind', ['joint_state', 'odometry'])
def test_a_broken_buffer_is_a_one_line_error(kind, damage):
    if kind == 'joint_state':
        good = serialize_message(joint_state(ROTOR_NAMES, 'velocity', [1.0] * 4))
        decode = cdr.decode_joint_state
    else:
        good = serialize_message(odometry((0.0,) * 7, (0.0,) * 6))
        decode = cdr.decode_odometry
    data = {'empty': b'', 'header only': good[:4], 'truncated': good[:len(good) // 2],
            'cut string': good[:14], 'big endian': b'\x00\x00\x00\x00' + good[4:],
            'too long': good + bytes(64),
            'count past the end': good[:12] + struct.pack('<I', 10**6) + good[16:]}[damage]
    with pytest.raises(ValueError) as err:
        decode(data)
    message = str(err.value)
    assert '\n' not in message and f'{len(data)} bytes' in message, message


def test_values_of_the_wrong_number_are_refused():
    with pytest.raises(ValueError, match='3 values'):
        cdr.JointStateEncoder(ROTOR_NAMES, 'velocity', 4).encode(0, [1.0] * 3)


def test_the_fast_path_reads_only_its_own_layout_and_agrees_with_the_full_decoder():
    values = [0.5 * i - 1 for i in range(12)]
    enc = cdr.JointStateEncoder(REWARD_NAMES, 'position', 12)
    data = enc.encode(STAMP_NS, values)
    assert enc.match(data) == (STAMP_NS, tuple(values))
    assert cdr.decode_joint_state(data)[3] == tuple(values)
    other = cdr.JointStateEncoder(REWARD_NAMES[:-1] + ['other'], 'position', 12)
    assert enc.match(other.encode(STAMP_NS, values)) is None  # another name: the full decoder
    assert enc.match(data[:-8]) is None and enc.match(data + bytes(64)) is None
    odom = cdr.OdometryEncoder()
    pose, twist = (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0), (4.0, 5.0, 6.0, 7.0, 8.0, 9.0)
    assert odom.match(odom.encode(STAMP_NS, pose, twist)) == (STAMP_NS, pose, twist)
    assert cdr.OdometryEncoder('map').match(odom.encode(STAMP_NS, pose, twist)) is None


def test_decode_state_keeps_a_fast_layout_for_each_pair_of_frames_it_sees():
    from quad_rl.ros import protocol
    pose, twist = (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0), (4.0, 5.0, 6.0, 7.0, 8.0, 9.0)
    for frames in [('map', 'quad_7/base_link'), ('world', 'quad_8/base_link')]:
        data = cdr.OdometryEncoder(*frames).encode(STAMP_NS, pose, twist)
        assert protocol.decode_state(data) == (STAMP_NS, pose, twist)  # the full decoder
        layout = next(lay for lay in protocol._ODOM_LAYOUTS if lay.frames == frames)
        assert layout.match(data) == protocol.decode_state(data)  # then the fast path


def multi_dof(names, frame_id, transforms=(), twists=(), wrenches=()):
    from geometry_msgs.msg import Transform, Twist, Wrench
    from sensor_msgs.msg import MultiDOFJointState
    msg = MultiDOFJointState(joint_names=list(names))
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(STAMP_NS, 1_000_000_000)
    for t in transforms:
        m = Transform()
        (m.translation.x, m.translation.y, m.translation.z, m.rotation.x, m.rotation.y,
         m.rotation.z, m.rotation.w) = t
        msg.transforms.append(m)
    for v in twists:
        m = Twist()
        m.linear.x, m.linear.y, m.linear.z, m.angular.x, m.angular.y, m.angular.z = v
        msg.twist.append(m)
    for w in wrenches:
        m = Wrench()
        m.force.x, m.force.y, m.force.z, m.torque.x, m.torque.y, m.torque.z = w
        msg.wrench.append(m)
    return msg


MULTI_DOF_CASES = [
    ('fleet state', ['quad_0/base_link', 'quad_1/base_link', 'quad_12/base_link'], 'world',
     ('transforms', 'twist')),
    ('disturbance', ['quad_3/base_link'], 'map', ('twist', 'wrench')),
    ('all three, no frame', ['a', 'bb'], '', ('transforms', 'twist', 'wrench')),
    ('no joints', [], 'world', ('transforms', 'twist')),
]


@pytest.mark.parametrize('label, names, frame_id, fields', MULTI_DOF_CASES,
                         ids=[c[0] for c in MULTI_DOF_CASES])
def test_multi_dof_joint_state_bytes_match_rclpy_both_ways(label, names, frame_id, fields):
    from sensor_msgs.msg import MultiDOFJointState
    rng = np.random.default_rng(len(names))
    arrays = {name: rng.normal(size=(len(names), size)) for name, size in cdr.MULTI_DOF_FIELDS
              if name in fields}
    if names:
        arrays[fields[0]][0, :3] = (NAN, -0.0, INF)
    enc = cdr.MultiDofEncoder(names, frame_id, fields)
    ours = enc.encode(STAMP_NS, **arrays)
    theirs = serialize_message(multi_dof(names, frame_id, *(
        arrays.get(name, np.empty((0, size))).tolist() for name, size in cdr.MULTI_DOF_FIELDS)))
    same_data(enc, ours, theirs)
    back = deserialize_message(ours, MultiDOFJointState)
    assert list(back.joint_names) == names and back.header.frame_id == frame_id
    stamp, frame, got_names, got = cdr.decode_multi_dof(theirs)
    assert (stamp, frame, got_names) == (STAMP_NS, frame_id, names)
    for name, size in cdr.MULTI_DOF_FIELDS:
        want = arrays.get(name, np.empty((0, size)))
        assert got[name].shape == want.shape
        assert got[name].tobytes() == np.ascontiguousarray(want, '<f8').tobytes()


def test_a_multi_dof_field_of_another_length_than_the_joints_is_refused():
    data = serialize_message(multi_dof(['a', 'b'], 'world', transforms=[[0.0] * 7]))
    with pytest.raises(ValueError, match='1 transforms for 2 joints'):
        cdr.decode_multi_dof(data)
    with pytest.raises(ValueError, match='truncated'):
        cdr.decode_multi_dof(serialize_message(multi_dof(['a'], 'w', [[0.0] * 7]))[:40])
