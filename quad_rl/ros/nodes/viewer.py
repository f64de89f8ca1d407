"""viewer node (``quad-rl view``): serves a running graph to Foxglove over a WebSocket
(foxglove-sdk). It joins the graph like any observer, by ROS_DOMAIN_ID and namespaces, and
forwards each namespace's loop topics as the CDR bytes they are, with their ros2msg schemas,
under the names a recorded bag has (so one layout, config/foxglove/quad_rl.json, opens both),
plus a 3D scene per namespace: the vehicle, the target and the disturbance force as an
arrow. A fleet's namespace (``/fleet_<j>``) forwards its fleet topics and has one scene with
every vehicle its states list. It samples (quad_rl.ros.scene): ``rate_hz`` times a second it
takes the newest message of each topic, so what it costs the loop does not grow with the
loop's rate; a bag has every message."""

from __future__ import annotations

import dataclasses
import sys

from std_msgs.msg import String

from quad_rl.bags.topics import FLEET_TOPICS, LOOP_TOPICS, header_stamp_ns, typestore
from quad_rl.config import field, require
from quad_rl.ros.nodes.recorder import message_class
from quad_rl.ros.params import ConfigNode, declare_config, reject_unknown_parameters
from quad_rl.ros.protocol import (FLEET_DISTURBANCE, FLEET_REWARD_DESCRIPTION, FLEET_STATE,
                                  LATCHED_QOS, REWARD_DESCRIPTION, is_fleet_namespace)
from quad_rl.ros.runtime import run_node
from quad_rl.ros.scene import OBSERVER_QOS, Fleet, SceneConfig, Vehicle, serve_sampled

# Forwarded as they are, under the names a bag has them.
FORWARDED = ('odom', 'reward', 'rotor_speed', 'disturbance/wrench')
FLEET_FORWARDED = ('fleet/state', 'fleet/reward', 'fleet/disturbance')


@dataclasses.dataclass
class ViewerConfig(SceneConfig):
    """What the viewer serves, and where."""

    host: str = field('127.0.0.1', 'Address the WebSocket server binds to.')
    port: int = field(8765, 'WebSocket port (0 = any free one, logged).')

    def validate(self) -> None:
        super().validate()
        require(isinstance(self.port, int) and 0 <= self.port < 65536, 'port', self.port,
                'an integer in 0..65535')


def ros_channel(topic: str, msgtype: str):
    """A Foxglove channel of CDR messages with the type's full ros2msg definition."""
    import foxglove
    msgdef, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return foxglove.Channel(topic, message_encoding='cdr', schema=foxglove.Schema(
        name=msgtype, encoding='ros2msg', data=msgdef.encode()))


class ViewerNode(ConfigNode):
    """Subscribes raw to each namespace's loop topics and logs them to Foxglove channels of
    the same names; each odom also moves the namespace's 3D scene (``<ns>/scene``)."""

    def __init__(self, **kwargs):
        super().__init__('viewer', **kwargs)
        import foxglove
        from foxglove.channels import SceneUpdateChannel
        self.cfg = declare_config(self, ViewerConfig)
        reject_unknown_parameters(self)
        self.subs = []
        self._scene = {}
        self._views: dict[str, Vehicle | Fleet] = {}
        for ns in self.cfg.namespaces:
            ns = ns.rstrip('/')
            fleet = is_fleet_namespace(ns)
            view = self._views[ns] = Fleet() if fleet else Vehicle()
            for rel in FLEET_FORWARDED if fleet else FORWARDED:
                name, msgtype = f'{ns}/{rel}', (FLEET_TOPICS if fleet else LOOP_TOPICS)[rel]
                channel = ros_channel(name, msgtype)
                self.subs.append(self.create_subscription(
                    message_class(msgtype), name,
                    lambda data, c=channel, n=ns, r=rel: self._on(c, n, r, data),
                    OBSERVER_QOS, raw=True))
            self.subs.append(self.create_subscription(
                String, f'{ns}/{FLEET_REWARD_DESCRIPTION if fleet else REWARD_DESCRIPTION}',
                view.take_description, LATCHED_QOS, raw=True))
            self._scene[ns] = SceneUpdateChannel(f'{ns}/scene')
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
        from foxglove.messages import SceneUpdate
        stamp = header_stamp_ns(data)
        channel.log(data, log_time=stamp)
        view = self._views[ns]
        if rel == 'disturbance/wrench':
            view.take_wrench(data)
        elif rel == FLEET_DISTURBANCE:
            view.take_disturbance(data)
        elif rel == 'odom':
            view.take_odom(data)
            self._scene[ns].log(SceneUpdate(entities=self._entities(ns, view)), log_time=stamp)
        elif rel == FLEET_STATE:
            view.take_state(data)
            self._scene[ns].log(SceneUpdate(entities=[
                e for name, vehicle in view.vehicles.items()
                for e in self._entities(name, vehicle)]), log_time=stamp)

    def _entities(self, ns: str, vehicle: Vehicle) -> list:
        from foxglove.messages import (ArrowPrimitive, Color, CubePrimitive, Pose, Quaternion,
                                       SceneEntity, SpherePrimitive, Timestamp, Vector3)
        x, y, z, qx, qy, qz, qw = vehicle.pose
        at = Vector3(x=x, y=y, z=z)
        frame = vehicle.frame
        stamp = Timestamp(sec=vehicle.stamp_ns // 10**9, nsec=vehicle.stamp_ns % 10**9)
        entities = [
            SceneEntity(timestamp=stamp, frame_id=frame, id=f'{ns}/vehicle', cubes=[
                CubePrimitive(pose=Pose(position=at, orientation=Quaternion(
                    x=qx, y=qy, z=qz, w=qw)), size=Vector3(x=0.09, y=0.09, z=0.025),
                    color=Color(r=0.2, g=0.5, b=0.9, a=1.0))])]
        if vehicle.target is not None:
            tx, ty, tz = vehicle.target
            entities.append(SceneEntity(
                timestamp=stamp, frame_id=frame, id=f'{ns}/target', spheres=[SpherePrimitive(
                    pose=Pose(position=Vector3(x=tx, y=ty, z=tz),
                              orientation=Quaternion(w=1.0)),
                    size=Vector3(x=0.05, y=0.05, z=0.05),
                    color=Color(r=0.1, g=0.8, b=0.2, a=0.8))]))
        arrow = vehicle.arrow(self.cfg.arrow_m_per_n)
        if arrow is not None:
            length, (qx, qy, qz, qw) = arrow
            entities.append(SceneEntity(
                timestamp=stamp, frame_id=frame, id=f'{ns}/disturbance', arrows=[ArrowPrimitive(
                    pose=Pose(position=at, orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                    shaft_length=length, shaft_diameter=0.01, head_length=0.03,
                    head_diameter=0.025, color=Color(r=0.9, g=0.3, b=0.1, a=1.0))]))
        return entities

    def destroy_node(self):
        self.server.stop()
        return super().destroy_node()


def run(args=None) -> int:
    return run_node(ViewerNode, args, serve=serve_sampled)


def main(args=None):
    sys.exit(run(args))
