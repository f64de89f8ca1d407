"""What a bag holds: the loop topics and their types, the CDR helpers that read a message's
stamp and a String's text, the ``episode`` topic's records, bag names, and :class:`BagError`,
the one error of every bag module."""

from __future__ import annotations

import json
import struct
import time
from functools import lru_cache

LOOP_TOPICS = {
    'odom': 'nav_msgs/msg/Odometry',
    'rotor_speed': 'sensor_msgs/msg/JointState',
    'rotor_cmd': 'sensor_msgs/msg/JointState',
    'reward': 'sensor_msgs/msg/JointState',
    'reward/description': 'std_msgs/msg/String',
    'disturbance/wrench': 'geometry_msgs/msg/WrenchStamped',
    'disturbance/wind': 'geometry_msgs/msg/Vector3Stamped',
    'episode': 'std_msgs/msg/String',
}
"""Relative loop topic -> type: what the recorder records by default."""
FLEET_TOPICS = {
    'fleet/state': 'sensor_msgs/msg/MultiDOFJointState',
    'fleet/rotor_cmd': 'sensor_msgs/msg/JointState',
    'fleet/reward': 'sensor_msgs/msg/JointState',
    'fleet/reward/description': 'std_msgs/msg/String',
    'fleet/disturbance': 'sensor_msgs/msg/MultiDOFJointState',
    'fleet/episode': 'std_msgs/msg/String',
}
"""Relative topic -> type of a fleet's loop (quad_rl.ros.protocol's fleet protocol): what a
fleet run records in each /fleet_<j>. Each message lists the vehicles it is about."""
OTHER_TOPICS = {'/clock': 'rosgraph_msgs/msg/Clock'}
"""Known topics that are not recorded by default (replay makes /clock from bag time)."""
STAMPED_TYPES = {t for t in (*LOOP_TOPICS.values(), *FLEET_TOPICS.values())
                 if t != 'std_msgs/msg/String'}
"""Types whose first field is a std_msgs/Header: their bag time is the header stamp."""
LATCHED_TOPICS = {'reward/description', 'fleet/reward/description'}


class BagError(RuntimeError):
    """A bag that cannot be written or read; the message is one line."""


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def split_topic(name: str) -> tuple[str, str]:
    """('/ns', 'odom') for '/ns/odom', ('/fleet_0', 'fleet/state') for '/fleet_0/fleet/state';
    ('', name) for a topic that is not a loop topic."""
    for rel in _BY_LENGTH:
        if name == f'/{rel}' or name.endswith(f'/{rel}'):
            return name[:-len(rel) - 1], rel
    return '', name


_BY_LENGTH = sorted([*LOOP_TOPICS, *FLEET_TOPICS], key=len, reverse=True)


def header_stamp_ns(data) -> int:
    """The header.stamp of a CDR message whose first field is a std_msgs/Header."""
    fmt = '<iI' if data[1] & 1 else '>iI'
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nanosec


def string_data(data) -> str:
    return typestore().deserialize_cdr(bytes(data), 'std_msgs/msg/String').data


def episode_end_record(start_stamp_ns: int, end_stamp_ns: int, outcome: str,
                       reason: str = '', episode: int | None = None) -> str:
    """The JSON of an episode-end record on the ``episode`` topic (published by the learner
    when it ends an episode early, e.g. 'cut short' because a node went quiet): it names the
    episode by the stamp of its first state, so the index can find it."""
    return json.dumps({'episode': episode, 'start_stamp_ns': int(start_stamp_ns),
                       'end_stamp_ns': int(end_stamp_ns), 'outcome': outcome,
                       'reason': reason})


def fleet_episode_records(info: dict) -> list[tuple[str, dict]]:
    """A ``fleet/episode`` record as ('/<vehicle>', ``episode`` record) pairs: a fleet record
    lists its vehicles and holds one value per vehicle of each per-vehicle field (the start
    stamp of a start record is the fleet's, one for all). A KeyError, TypeError or
    ValueError for a record that is not one."""
    vehicles = info['vehicles']
    per_vehicle = [k for k in ('episode', 'seed', 'position_m') if k in info]
    if 'outcome' in info:
        per_vehicle.append('start_stamp_ns')
    for key in per_vehicle:
        if len(info[key]) != len(vehicles):
            raise ValueError(f'fleet/episode {key} has {len(info[key])} values for '
                             f'{len(vehicles)} vehicles')
    return [(f'/{str(v).strip("/")}', {**info, **{k: info[k][i] for k in per_vehicle}})
            for i, v in enumerate(vehicles)]


def episode_record_stamp_ns(info: dict) -> int:
    """The bag time of an ``episode`` record: its episode's start, or for an end record, the
    episode's last state."""
    return int(info.get('end_stamp_ns', info['start_stamp_ns']))


def vehicle_namespace(name: str) -> str:
    """'/quad_<n>' of a fleet message's per-vehicle name ('quad_<n>/base_link',
    'quad_<n>/rotor_0', 'quad_<n>/reward', ...)."""
    return '/' + name.split('/')[0]


def fleet_vehicles(data) -> list[str]:
    """'/quad_<n>' of each vehicle a fleet/state message lists (its joint names, the body
    frames quad_<n>/base_link), read from the CDR bytes; the names of a layout seen before
    are matched, not decoded (a fleet's steps all list the same vehicles)."""
    for prefix, vehicles in _FLEET_LAYOUTS:
        if data[12:12 + len(prefix)] == prefix:
            return vehicles
    from quad_rl.cdr import multi_dof_names
    names, end = multi_dof_names(data, 'fleet/state')
    vehicles = [vehicle_namespace(name) for name in names]
    if len(_FLEET_LAYOUTS) < 64:
        _FLEET_LAYOUTS.append((bytes(data[12:end]), vehicles))
    return vehicles


_FLEET_LAYOUTS: list[tuple[bytes, list[str]]] = []


def default_bag_name() -> str:
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
