"""The Foxglove live view: a viewer process joins a flying graph by domain and namespace and
serves it over a WebSocket; a real WebSocket client lists its channels and gets the odom the
simulator published, byte for byte, at the same stamps, and the 3D scene."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import threading
import time

import numpy as np
import pytest

from foxglove_client import FoxgloveClient
from quad_rl.bags.topics import LOOP_TOPICS
from quad_rl.paths import share_dir
from quad_rl.cdr import decode_odometry
from quad_rl.ros.graph import fly_over_topics, node_executable, params_args
from quad_rl.ros.nodes.recorder import message_class
from quad_rl.ros.nodes.viewer import FORWARDED
from quad_rl.ros.protocol import REWARD_NAMES
from quad_rl.ros.scene import x_onto


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def connect(port: int, timeout_s: float = 20.0) -> FoxgloveClient:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return FoxgloveClient('127.0.0.1', port)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def collect(client: FoxgloveClient) -> tuple[list, threading.Thread]:
    """(the data messages the client gets, in order, and the thread that reads them until
    the client is closed)."""
    got: list = []

    def read():
        try:
            while True:
                kind, msg = client.next_message()
                if kind == 'data':
                    got.append(msg)
        except OSError:
            pass
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return got, reader


@pytest.mark.slow
def test_a_websocket_client_sees_the_flight_the_graph_published(ros_env, ros_namespace):
    port = free_port()
    viewer = subprocess.Popen(
        [str(node_executable('viewer'))] + params_args(overrides={
            'namespaces': [ros_namespace], 'port': port}), env=ros_env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        client = connect(port)
        while not any(c['topic'] == f'{ros_namespace}/scene' for c in client.channels.values()):
            client.next_message()
        topics = {c['topic']: c for c in client.channels.values()}
        for rel in ('odom', 'reward', 'rotor_speed', 'disturbance/wrench', 'scene'):
            assert f'{ros_namespace}/{rel}' in topics, sorted(topics)
        odom = topics[f'{ros_namespace}/odom']
        assert (odom['encoding'], odom['schemaName'], odom['schemaEncoding']) == (
            'cdr', 'nav_msgs/msg/Odometry', 'ros2msg')
        assert 'geometry_msgs/PoseWithCovariance pose' in odom['schema']
        subs = client.subscribe([f'{ros_namespace}/odom', f'{ros_namespace}/scene'])
        got, reader = collect(client)
        time.sleep(0.5)  # the viewer's subscriptions match the simulator's publishers
        # Composed, so that the test's observer keeps up with the loop however busy the
        # machine; the simulator starts once it, the controller and the viewer listen.
        # 2400 steps: a quiet machine flies them in about a second, enough for 30 Hz samples.
        traj, _ = fly_over_topics({'odom_subscribers': 3}, {'episode_steps': 2400},
                                  composed=True, namespace=ros_namespace)
        time.sleep(1.0)
        client.close()
        reader.join(5.0)
    finally:
        viewer.terminate()
        _, err = viewer.communicate(timeout=10)
    by_stamp = {int(round(t * 1e9)): row for t, *row in traj}
    odoms = [(log_time, decode_odometry(payload)) for sub, log_time, payload in got
             if subs[sub].endswith('/odom')]
    # Sampled at 30 Hz of wall time: a few of the states, each exactly as published.
    assert 5 <= len(odoms) < len(traj) / 2, (len(odoms), len(traj), err[-2000:])
    for log_time, (stamp, frame, child, pose, _) in odoms:
        assert log_time == stamp and (frame, child) == ('world', f'{ros_namespace[1:]}/base_link')
        assert np.array_equal(pose[:3], by_stamp[stamp])
    assert any(subs[sub].endswith("/scene") for sub, _, _ in got), err[-3000:]


def test_the_layout_plots_fields_that_the_live_view_and_a_bag_both_have():
    layout = json.loads((share_dir() / 'config' / 'foxglove' / 'quad_rl.json').read_text())
    script = next(iter(layout['userNodes'].values()))['sourceCode']
    outputs = re.findall(r'export const output = "([^"]+)"', script)
    inputs = re.findall(r'export const inputs = \["([^"]+)"\]', script)
    assert inputs == ['/quad_0/odom'] and len(outputs) == 1
    panels = [p for p in layout['configById'].values() if 'paths' in p]
    assert len(panels) >= 6
    for panel in panels:
        for entry in panel['paths']:
            topic, _, fields = entry['value'].partition('.')
            if topic == outputs[0]:
                continue
            rel = topic[len('/quad_0/'):]
            # A topic the viewer forwards and the recorder records, and a field its type has.
            assert topic.startswith('/quad_0/') and rel in FORWARDED and rel in LOOP_TOPICS
            value = message_class(LOOP_TOPICS[rel])()
            for part in fields.split('.'):
                name, _, index = part.partition('[')
                value = getattr(value, name)
                if index:  # reward.position[i]: the i-th of REWARD_NAMES
                    assert REWARD_NAMES[int(index[:-1])] == entry['label'], entry
    shown = {t for p in layout['configById'].values() for t in p.get('topics', {})}
    assert shown == {'/quad_0/scene', '/quad_0/odom'}


@pytest.mark.parametrize('u', [(1, 0, 0), (-1, 0, 0), (0, 0, 1), (0.6, -0.8, 0), (1, 2, -2)])
def test_the_disturbance_arrow_points_along_the_force(u):
    from scipy.spatial.transform import Rotation
    u = np.asarray(u, float) / np.linalg.norm(u)
    assert np.allclose(Rotation.from_quat(x_onto(u)).apply([1.0, 0.0, 0.0]), u)


@pytest.mark.slow
def test_a_websocket_client_sees_every_vehicle_of_a_fleet(ros_env, rclpy_context, ros_namespace):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import MultiDOFJointState

    from quad_rl.ros.protocol import LOOP_QOS, FleetLayout
    fleet = f'{ros_namespace}/fleet_0'
    layout = FleetLayout(0, 3)
    port = free_port()
    viewer = subprocess.Popen(
        [str(node_executable('viewer'))] + params_args(overrides={
            'namespaces': [fleet], 'port': port}), env=ros_env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    node = Node('graph', context=rclpy_context)
    try:
        client = connect(port)
        while not any(c['topic'] == f'{fleet}/scene' for c in client.channels.values()):
            client.next_message()
        topics = {c['topic']: c for c in client.channels.values()}
        for rel in ('fleet/state', 'fleet/reward', 'fleet/disturbance', 'scene'):
            assert f'{fleet}/{rel}' in topics, sorted(topics)
        assert topics[f'{fleet}/fleet/state']['schemaName'] == (
            'sensor_msgs/msg/MultiDOFJointState')
        subs = client.subscribe([f'{fleet}/fleet/state', f'{fleet}/scene'])
        got, reader = collect(client)
        states = node.create_publisher(MultiDOFJointState, f'{fleet}/fleet/state', LOOP_QOS)
        executor = SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(node)
        sent = {}
        deadline, k = time.monotonic() + 20, 0
        while time.monotonic() < deadline and sum(
                subs[s].endswith('/scene') for s, _, _ in got) < 5:
            k += 1
            stamp = k * 10**9 // 30
            sent[stamp] = layout.encode_state(stamp, range(3), np.tile(
                [0.01 * k, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], (3, 1)), np.zeros((3, 6)))
            states.publish(sent[stamp])
            executor.spin_once(timeout_sec=0.02)
        client.close()
        reader.join(5.0)
    finally:
        node.destroy_node()
        viewer.terminate()
        _, err = viewer.communicate(timeout=10)
    forwarded = [(t, bytes(p)) for s, t, p in got if subs[s].endswith('/fleet/state')]
    scenes = [bytes(p) for s, _, p in got if subs[s].endswith('/scene')]
    assert forwarded and len(scenes) >= 5, err[-3000:]
    # Forwarded as published (a sample of them), and one scene with every vehicle in it.
    assert all(payload[:len(sent[t])] == sent[t] for t, payload in forwarded)
    assert all(f'/quad_{i}/vehicle'.encode() in scenes[-1] for i in range(3))
