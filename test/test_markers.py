"""The markers node process, in a domain of its own, shows two namespaces' states as
RViz markers: the test publishes each namespace's odom (its own frames), wrench and reward
description as the graph does, and checks every MarkerArray it gets against them: the vehicle
at the odom pose of that stamp, in the odom's frame, the arrow from it along the force and
2 m per N long (deleted where there is no force), the target at the described target."""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from quad_rl.cdr import OdometryEncoder, decode_odometry
from quad_rl.ros.graph import node_executable, params_args
from quad_rl.ros.nodes.simulator import body_frame
from quad_rl.ros.protocol import LATCHED_QOS, LOOP_QOS, ns_to_stamp, stamp_ns

# Per namespace: world frame, force (N), target (m).
CASES = {'a': ('map', (0.3, -0.4, 0.0), [0.5, 0.0, 1.5]),
         'b': ('world', (0.0, 0.0, 0.0), [-1.0, 2.0, 0.5])}


def pose_at(ns: str, k: int) -> tuple:
    """A pose of its own for each namespace and step (a unit quaternion, tilted about x)."""
    angle = 0.01 * k
    return (k * 0.01 + (ns == 'b'), -0.5, 1.0 + 0.001 * k,
            np.sin(angle / 2), 0.0, 0.0, np.cos(angle / 2))


def test_markers_show_each_namespace_at_its_state(ros_env, rclpy_context, ros_namespace):
    spaces = {f'{ros_namespace}/{name}': case for name, case in CASES.items()}
    proc = subprocess.Popen(
        [str(node_executable('markers'))] + params_args(overrides={
            'namespaces': list(spaces), 'rate_hz': 20.0}), env=ros_env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    node = Node('graph', context=rclpy_context)
    try:
        got: list[MarkerArray] = []
        node.create_subscription(MarkerArray, '/markers', got.append, 10)
        pubs = {}
        for ns, (world, force, target) in spaces.items():
            description = node.create_publisher(String, f'{ns}/reward/description',
                                                LATCHED_QOS)
            description.publish(String(data=json.dumps({'parameters': {
                'target_position_m': target}})))
            pubs[ns] = (OdometryEncoder(world, body_frame(ns)),
                        node.create_publisher(Odometry, f'{ns}/odom', LOOP_QOS),
                        node.create_publisher(WrenchStamped, f'{ns}/disturbance/wrench',
                                              LOOP_QOS), description)
        executor = SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(node)
        poses: dict[tuple[str, int], tuple] = {}
        k = 0

        def shown() -> set:
            return {(m.ns, m.id) for a in got for m in a.markers if m.action == Marker.ADD}
        want = {(ns.lstrip('/'), i) for ns in spaces for i in (0, 1)} | {
            (f'{ros_namespace}/a'.lstrip('/'), 2)}
        deadline = time.monotonic() + 20
        while not want <= shown() and time.monotonic() < deadline:
            k += 1
            for ns, (world, force, _) in spaces.items():
                encoder, odom, wrench, _ = pubs[ns]
                stamp = k * 10**9 // 30
                msg = WrenchStamped()
                msg.header.stamp, msg.header.frame_id = ns_to_stamp(stamp), world
                msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = force
                if (ns.lstrip('/'), 0) in shown():  # states first: no force is known yet
                    wrench.publish(msg)
                poses[ns.lstrip('/'), stamp] = pose_at(ns[-1], k)
                odom.publish(encoder.encode(stamp, poses[ns.lstrip('/'), stamp], [0.0] * 6))
            executor.spin_once(timeout_sec=0.02)
        assert want <= shown(), (sorted(shown()), proc.poll(), proc.stderr if proc.poll()
                                 is None else proc.communicate()[1])
    finally:
        node.destroy_node()
        proc.terminate()
        proc.communicate(timeout=10)
    from scipy.spatial.transform import Rotation
    arrows = set()  # the namespaces whose force has been shown
    for array in got:
        for m in array.markers:
            ns = '/' + m.ns
            world, force, target = spaces[ns]
            pose = poses[m.ns, stamp_ns(m.header.stamp)]  # a state that was published
            at = [m.pose.position.x, m.pose.position.y, m.pose.position.z]
            q = [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                 m.pose.orientation.w]
            assert m.header.frame_id == world
            if m.id == 0:
                assert m.type == Marker.CUBE and np.allclose(at + q, pose)
            elif m.id == 1:
                assert m.type == Marker.SPHERE and np.allclose(at, target)
            elif not any(force) or (m.action == Marker.DELETE and m.ns not in arrows):
                # no force, or none taken yet: the node samples odom and wrench on their own,
                # so a state may be shown before the first wrench (seen once under load)
                assert m.id == 2 and m.action == Marker.DELETE
            else:
                arrows.add(m.ns)
                assert m.id == 2 and m.type == Marker.ARROW and m.action == Marker.ADD
                assert np.allclose(at, pose[:3])
                f = np.array(force)
                assert np.allclose(Rotation.from_quat(q).apply([1.0, 0.0, 0.0]),
                                   f / np.linalg.norm(f))
                assert m.scale.x == pytest.approx(2.0 * np.linalg.norm(f))
    # The states of a came before any wrench: its first disturbance marker deletes the arrow.
    first = next(m for a in got for m in a.markers if m.ns == f'{ros_namespace}/a'.lstrip('/')
                 and m.id == 2)
    assert first.action == Marker.DELETE


def test_body_frames_are_per_namespace():
    assert [body_frame(ns) for ns in ('/', '/quad_0', '/a/b')] == [
        'base_link', 'quad_0/base_link', 'a/b/base_link']


def test_markers_show_each_vehicle_of_a_fleet_at_its_state(
        ros_env, rclpy_context, ros_namespace):
    """... and publish each vehicle's state as its own odom, where its node set would."""
    from sensor_msgs.msg import MultiDOFJointState

    from quad_rl.ros.protocol import FleetLayout
    fleet = f'{ros_namespace}/fleet_1'
    layout = FleetLayout(3, 3, 'map')  # vehicles quad_3 .. quad_5
    forces = np.array([[0.3, -0.4, 0.0], [0.0, 0.0, 0.0], [0.0, 0.2, 0.1]])
    target = [0.5, 0.0, 1.5]
    proc = subprocess.Popen(
        [str(node_executable('markers'))] + params_args(overrides={
            'namespaces': [fleet], 'rate_hz': 20.0}), env=ros_env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    node = Node('graph', context=rclpy_context)
    try:
        got: list[MarkerArray] = []
        node.create_subscription(MarkerArray, '/markers', got.append, 10)
        description = node.create_publisher(String, f'{fleet}/fleet/reward/description',
                                            LATCHED_QOS)
        description.publish(String(data=json.dumps({'parameters': {
            'target_position_m': target}, 'vehicles': layout.vehicles})))
        states = node.create_publisher(MultiDOFJointState, f'{fleet}/fleet/state', LOOP_QOS)
        disturbances = node.create_publisher(MultiDOFJointState, f'{fleet}/fleet/disturbance',
                                             LOOP_QOS)
        executor = SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(node)
        poses: dict[tuple[str, int], tuple] = {}
        twists: dict[tuple[str, int], np.ndarray] = {}
        odoms: dict[str, list] = {v: [] for v in layout.vehicles}
        for v in layout.vehicles:
            node.create_subscription(Odometry, f'{ros_namespace}/{v}/odom', odoms[v].append,
                                     10, raw=True)

        def shown() -> set:
            return {(m.ns, m.id) for a in got for m in a.markers if m.action == Marker.ADD}
        want = {(v, i) for v in layout.vehicles for i in (0, 1)} | {
            ('quad_3', 2), ('quad_5', 2)}
        deadline, k = time.monotonic() + 20, 0
        while not (want <= shown() and all(odoms.values())) and time.monotonic() < deadline:
            k += 1
            stamp = k * 10**9 // 30
            rows = [pose_at('ab'[i % 2], k + 10 * i) for i in range(3)]
            moving = np.arange(18.0).reshape(3, 6) * 0.1 + k
            for v, row, twist in zip(layout.vehicles, rows, moving):
                poses[v, stamp], twists[v, stamp] = row, twist
            states.publish(layout.encode_state(stamp, range(3), rows, moving))
            if ('quad_3', 0) in shown():  # states first: no force is known yet
                disturbances.publish(layout.encode_disturbance(
                    stamp, range(3), np.hstack([forces, np.zeros((3, 3))]), np.zeros((3, 3))))
            executor.spin_once(timeout_sec=0.02)
        assert want <= shown() and all(odoms.values()), (
            sorted(shown()), {v: len(o) for v, o in odoms.items()}, proc.poll(),
            proc.stderr if proc.poll() is None else proc.communicate()[1])
    finally:
        node.destroy_node()
        proc.terminate()
        proc.communicate(timeout=10)
    for v, taken in odoms.items():  # each an Odometry of that vehicle's state at its stamp
        for data in taken:
            t, frame, child, pose, twist = decode_odometry(data)
            assert (frame, child) == ('map', f'{v}/base_link')
            assert pose == poses[v, t] and np.array_equal(twist, twists[v, t])
    for array in got:
        for m in array.markers:
            force = forces[layout.vehicles.index(m.ns)]
            pose = poses[m.ns, stamp_ns(m.header.stamp)]  # that vehicle's state at that stamp
            at = [m.pose.position.x, m.pose.position.y, m.pose.position.z]
            assert m.header.frame_id == 'map'
            if m.id == 0:
                assert m.type == Marker.CUBE and np.allclose(at + [
                    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                    m.pose.orientation.w], pose)
            elif m.id == 1:
                assert m.type == Marker.SPHERE and np.allclose(at, target)
            elif m.action == Marker.ADD:
                assert m.type == Marker.ARROW and np.allclose(at, pose[:3])
                assert m.scale.x == pytest.approx(2.0 * np.linalg.norm(force))
            else:  # no force, or none taken yet
                assert m.id == 2
    # quad_4 has no force: its arrow is never shown.
    assert ('quad_4', 2) not in shown()
