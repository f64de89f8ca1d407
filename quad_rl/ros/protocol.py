"""The wire protocol of the lockstep graph, in one place: topic names, QoS profiles, message <->
core conversions, the reward record's schema, reset requests, and the learner-side client of
the protocol that the controller node and the graph env share."""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from quad_rl.physics import QuadState

ROTOR_NAMES = [f'rotor_{i}' for i in range(4)]

# QoS of the lockstep loop: reliable and volatile, so no step is dropped and a late joiner
# never sees an old step. The loop itself has one step in flight; the depth of 100 is for
# observers (recorders, monitors) that fall behind for a moment, which a keep-last writer
# would otherwise overwrite before they take them.
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def env_namespace(index: int) -> str:
    """The namespace of the index-th env's simulator/reward(/disturbance) nodes."""
    return f'/quad_{index}'


def ticks_to_stamp(tick: int, freq_hz: int, stamp: Time | None = None) -> Time:
    """Sim time of physics tick ``tick`` as a ROS time, exact in integer nanoseconds."""
    ns = tick * 1_000_000_000 // freq_hz
    stamp = stamp or Time()
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class OdometryWriter:
    """Fills one reused Odometry message from a QuadState: pose in ``world``, twist in
    ``base_link`` (REP-105)."""

    def __init__(self):
        self.msg = Odometry()
        self.msg.header.frame_id = 'world'
        self.msg.child_frame_id = 'base_link'

    def fill(self, state: QuadState, stamp: Time) -> Odometry:
        msg = self.msg
        msg.header.stamp = stamp
        pose, twist = msg.pose.pose, msg.twist.twist
        pose.position.x, pose.position.y, pose.position.z = state.position_m.tolist()
        q = state.quaternion_xyzw.tolist()
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
        twist.linear.x, twist.linear.y, twist.linear.z = state.velocity_body_mps.tolist()
        w = state.angular_velocity_rad_s.tolist()
        twist.angular.x, twist.angular.y, twist.angular.z = w
        return msg


def odometry_to_state(msg: Odometry, rotor_rpm: np.ndarray | None = None) -> QuadState:
    pose, twist = msg.pose.pose, msg.twist.twist
    o = pose.orientation
    return QuadState(position_m=np.array([pose.position.x, pose.position.y, pose.position.z]),
                     quaternion_xyzw=np.array([o.x, o.y, o.z, o.w]),
                     velocity_body_mps=np.array([twist.linear.x, twist.linear.y,
                                                 twist.linear.z]),
                     angular_velocity_rad_s=np.array([twist.angular.x, twist.angular.y,
                                                      twist.angular.z]),
                     rotor_rpm=np.zeros(4) if rotor_rpm is None else rotor_rpm)


def invalid_odometry_field(msg: Odometry) -> tuple[str, list[float]] | None:
    """(name, values) of the first pose or twist field of ``msg`` with a NaN or infinite
    value (what a node uses of an Odometry), or None if all are finite."""
    pose, twist = msg.pose.pose, msg.twist.twist
    p, o, v, w = pose.position, pose.orientation, twist.linear, twist.angular
    for name, values in (('pose.pose.position', [p.x, p.y, p.z]),
                         ('pose.pose.orientation', [o.x, o.y, o.z, o.w]),
                         ('twist.twist.linear', [v.x, v.y, v.z]),
                         ('twist.twist.angular', [w.x, w.y, w.z])):
        if not all(math.isfinite(x) for x in values):
            return name, values
    return None


def screen_odometry(logger, msg: Odometry, last_ns: int, consequence: str) -> tuple[int, bool]:
    """The stamp of ``msg`` and whether an observer of the state (reward, disturbance) may use
    it: a state not newer than ``last_ns`` is stale, from an earlier step or episode (sim time
    never runs backwards; a warning), one with a NaN or infinite pose or twist is broken (an
    error). Each gets one log line ending in ``consequence``. The caller counts a broken
    state's stamp as seen, so a repeat of it is stale."""
    t = stamp_ns(msg.header.stamp)
    if t <= last_ns:
        logger.warning(f'stale odom: header.stamp={t * 1e-9:.9f} s is not newer than the last '
                       f'state (t={last_ns * 1e-9:.9f} s): {consequence}')
        return t, False
    bad = invalid_odometry_field(msg)
    if bad is not None:
        logger.error(f'odom at t={t * 1e-9:.6f} s rejected: {bad[0]}={bad[1]} is invalid: '
                     f'expected finite numbers: {consequence}')
        return t, False
    return t, True


def rotor_message(rad_s, stamp: Time, msg: JointState | None = None) -> JointState:
    """Rotor speeds (rad/s) as a JointState named rotor_0..3."""
    msg = msg or JointState(name=list(ROTOR_NAMES))
    msg.header.stamp = stamp
    msg.velocity = np.asarray(rad_s, float).tolist()
    return msg


def rotor_command_from_message(msg: JointState) -> np.ndarray:
    """The rotor speeds (rad/s) of a rotor_cmd JointState, or a one-line ValueError if its
    names are not rotor_0..3 (empty names are accepted: the order is then the contract)."""
    if msg.name and list(msg.name) != ROTOR_NAMES:
        raise ValueError(f'rotor_cmd names {list(msg.name)} are invalid: expected '
                         f'{ROTOR_NAMES}')
    return np.asarray(msg.velocity, dtype=float)


def parameter(name: str, value) -> Parameter:
    """A typed rcl_interfaces Parameter (int, float, bool, str or list of floats)."""
    pv = ParameterValue()
    if isinstance(value, bool):
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, str):
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, value
    else:
        pv.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        pv.double_array_value = [float(v) for v in value]
    return Parameter(name=name, value=pv)


def parameter_value(param: Parameter):
    """The Python value of a typed rcl_interfaces Parameter."""
    value = parameter_value_to_python(param.value)
    return list(value) if not isinstance(value, (bool, int, float, str, type(None))) else value
