"""viewer node (``quad-rl view``): serves a running graph to Foxglove over a WebSocket
(foxglove-sdk). It joins the graph like any observer, by ROS_DOMAIN_ID and namespaces, and
forwards each namespace's loop topics as the CDR bytes they are, with their ros2msg schemas,
under the names a recorded bag has (so one layout, config/foxglove/quad_rl.json, opens both),
plus a 3D scene per namespace: the vehicle, the target and the disturbance force as an
arrow. It samples: ``rate_hz`` times a second it takes the newest message of each topic
(best effort, depth 1), so what it costs the loop does not grow with the loop's rate; a bag
has every message."""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import String

from quad_rl.bags.topics import LOOP_TOPICS, header_stamp_ns, string_data, typestore
from quad_rl.config import field, require
from quad_rl.ros.cdr import decode_odometry, decode_wrench
from quad_rl.ros.nodes.recorder import message_class
from quad_rl.ros.params import declare_config, reject_unknown_parameters
from quad_rl.ros.protocol import LATCHED_QOS, LOOP_QOS
from quad_rl.ros.runtime import run_node

# Forwarded as they are, under the names a bag has them.
FORWARDED = ('odom', 'reward', 'rotor_speed', 'disturbance/wrench')
# The loop's, but best effort and only the newest message: the loop's publishers never
# resend to (or wait for) the viewer, which takes what is there when it samples.
OBSERVER_QOS = copy.copy(LOOP_QOS)
OBSERVER_QOS.reliability = ReliabilityPolicy.BEST_EFFORT
OBSERVER_QOS.depth = 1


@dataclasses.dataclass
class ViewerConfig:
    """What the viewer serves, and where."""

    namespaces: list = field(['/quad_0'], 'Namespaces of the simulator/reward pairs to show.')
    host: str = field('127.0.0.1', 'Address the WebSocket server binds to.')
    port: int = field(8765, 'WebSocket port (0 = any free one, logged).')
    rate_hz: float = field(30.0, 'How often the newest message of each topic is taken and '
                           'served (and the 3D scene updated), per s of wall time.')
    arrow_m_per_n: float = field(2.0, 'Length of the disturbance arrow per newton, m.')

    def validate(self) -> None:
        require(len(self.namespaces) > 0 and all(isinstance(n, str) and n.startswith('/')
                                                 for n in self.namespaces),
                'namespaces', self.namespaces, 'a list of absolute namespaces like /quad_0')
        require(isinstance(self.port, int) and 0 <= self.port < 65536, 'port', self.port,
                'an integer in 0..65535')
        require(self.rate_hz > 0, 'rate_hz', self.rate_hz, 'a value > 0')
        require(self.arrow_m_per_n > 0, 'arrow_m_per_n', self.arrow_m_per_n, 'a value > 0')


def ros_channel(topic: str, msgtype: str):
    """A Foxglove channel of CDR messages with the type's full ros2msg definition."""
    import foxglove
    msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return foxglove.Channel(topic, message_encoding='cdr', schema=foxglove.Schema(
        name=msgtype, encoding='ros2msg', data=msgdef.encode()))


def x_onto(u) -> tuple[float, float, float, float]:
    """The (x, y, z, w) quaternion that turns +x onto the unit vector ``u`` (an arrow points
    along +x of its pose): half-way between them, about x cross u."""
    w, x, y, z = 1.0 + u[0], 0.0, -u[2], u[1]
    scale = (w * w + y * y + z * z) ** 0.5
    if scale < 1e-9:  # u is -x: half a turn about z
        return 0.0, 0.0, 1.0, 0.0
    return x / scale, y / scale, z / scale, w / scale


class ViewerNode(Node):
    """Subscribes raw to each namespace's loop topics and logs them to Foxglove channels of
    the same names; each odom also moves the namespace's 3D scene (``<ns>/scene``)."""

    def __init__(self, **kwargs):
        super().__init__('viewer', **kwargs)
        import foxglove
        from foxglove.channels import SceneUpdateChannel
        self.cfg = declare_config(self, ViewerConfig)
        reject_unknown_parameters(self)
        self._subs = []
        self._scene = {}
        self._target = {}
        self._force = {}
        for ns in self.cfg.namespaces:
            ns = ns.rstrip('/')
            for rel in FORWARDED:
                name, msgtype = f'{ns}/{rel}', LOOP_TOPICS[rel]
                channel = ros_channel(name, msgtype)
                self._subs.append(self.create_subscription(
                    message_class(msgtype), name,
                    lambda data, c=channel, n=ns, r=rel: self._on(c, n, r, data),
                    OBSERVER_QOS, raw=True))
            self._subs.append(self.create_subscription(
                String, f'{ns}/reward/description',
                lambda data, n=ns: self._on_description(n, data), LATCHED_QOS,
                raw=True))
            self._scene[ns] = SceneUpdateChannel(f'{ns}/scene')
            self._target[ns] = [0.0, 0.0, 1.0]
            self._force[ns] = (0.0, 0.0, 0.0)
        # Started once every channel exists: a client that connects during start-up then gets
        # them all in its first advertisement (one added later was refused as unknown when
        # subscribed at once, foxglove-sdk 0.30.3).
        self.server = foxglove.start_server(name='quad_rl', host=self.cfg.host,
                                            port=self.cfg.port)
        self.get_logger().info(f'serving {", ".join(self.cfg.namespaces)} to Foxglove at '
                               f'ws://{self.cfg.host}:{self.server.port}')

    @property
    def port(self) -> int:
        return self.server.port

    def _on(self, channel, ns: str, rel: str, data: bytes) -> None:
        stamp = header_stamp_ns(data)
        channel.log(data, log_time=stamp)
        if rel == 'disturbance/wrench':
            self._force[ns] = decode_wrench(data)[1]
        elif rel == 'odom':
            self._scene[ns].log(self._scene_of(ns, decode_odometry(data)[3], stamp),
                                log_time=stamp)

    def _on_description(self, ns: str, data: bytes) -> None:
        params = json.loads(string_data(data)).get('parameters', {})
        self._target[ns] = list(params.get('target_position_m', self._target[ns]))

    def _scene_of(self, ns: str, pose, stamp_ns: int):
        from foxglove.messages import (ArrowPrimitive, Color, CubePrimitive, Pose, Quaternion,
                                       SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
                                       Vector3)
        x, y, z, qx, qy, qz, qw = pose
        at = Vector3(x=x, y=y, z=z)
        fx, fy, fz = self._force[ns]
        norm = (fx * fx + fy * fy + fz * fz) ** 0.5
        stamp = Timestamp(sec=stamp_ns // 10**9, nsec=stamp_ns % 10**9)
        entities = [
            SceneEntity(timestamp=stamp, frame_id='world', id=f'{ns}/vehicle', cubes=[
                CubePrimitive(pose=Pose(position=at, orientation=Quaternion(
                    x=qx, y=qy, z=qz, w=qw)), size=Vector3(x=0.09, y=0.09, z=0.025),
                    color=Color(r=0.2, g=0.5, b=0.9, a=1.0))]),
            SceneEntity(timestamp=stamp, frame_id='world', id=f'{ns}/target', spheres=[
                SpherePrimitive(pose=Pose(position=Vector3(
                    x=self._target[ns][0], y=self._target[ns][1], z=self._target[ns][2]),
                    orientation=Quaternion(w=1.0)), size=Vector3(x=0.05, y=0.05, z=0.05),
                    color=Color(r=0.1, g=0.8, b=0.2, a=0.8))])]
        if norm > 0:
            qx, qy, qz, qw = x_onto((fx / norm, fy / norm, fz / norm))
            arrow = ArrowPrimitive(
                pose=Pose(position=at, orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                shaft_length=norm * self.cfg.arrow_m_per_n, shaft_diameter=0.01,
                head_length=0.03, head_diameter=0.025, color=Color(r=0.9, g=0.3, b=0.1, a=1.0))
            entities.append(SceneEntity(timestamp=stamp, frame_id='world',
                                        id=f'{ns}/disturbance', arrows=[arrow]))
        return SceneUpdate(entities=entities)

    def destroy_node(self):
        self.server.stop()
        return super().destroy_node()


def serve(node: ViewerNode) -> None:
    """``rate_hz`` times a second, run the callback of each subscription that holds a message
    (its newest), then sleep."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    period = 1.0 / node.cfg.rate_hz
    try:
        while node.context.ok():
            started = time.monotonic()
            for _ in node._subs:
                executor.spin_once(timeout_sec=0.0)
            time.sleep(max(0.0, period - (time.monotonic() - started)))
    finally:
        executor.shutdown()


def run(args=None) -> int:
    return run_node(ViewerNode, args, serve=serve)


def main(args=None):
    sys.exit(run(args))
