"""markers node (``ros2 run quad_rl markers``): the running graph for RViz or Foxglove as one
``visualization_msgs/MarkerArray`` on ``markers``: per namespace (marker ``ns`` = the
namespace without its slash) the vehicle (a box at the odom pose), the target (a sphere at
``reward/description``'s target, once there is one) and the disturbance force (an arrow from
the vehicle along the force, ``arrow_m_per_n`` long per newton; deleted while there is no
force), each in the odom's frame (the simulator's ``world_frame``) and stamped with the odom's
stamp. It samples like the Foxglove viewer (quad_rl.ros.scene): ``rate_hz`` times a second
the newest message of each topic, one MarkerArray for every namespace with a new state, so
the lockstep loop never waits for it and what it costs does not grow with the loop's rate.
A fleet's namespace (``/fleet_<j>``) shows each of its vehicles so, marker ``ns`` = the
vehicle's name (``quad_<n>``), from the fleet's messages; with ``vehicle_odom`` each of those
vehicles' sampled states is also published as ``nav_msgs/Odometry`` on ``quad_<n>/odom`` beside
the fleet's namespace (``/fleet_0`` -> ``/quad_3/odom``), the topic the vehicle's own node
set would have, for RViz's Odometry display and other one-vehicle tools."""

from __future__ import annotations

import dataclasses
import sys

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import MultiDOFJointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from quad_rl.cdr import OdometryEncoder
from quad_rl.config import field
from quad_rl.ros.params import ConfigNode, declare_config, reject_unknown_parameters
from quad_rl.ros.protocol import (FLEET_DISTURBANCE, FLEET_REWARD_DESCRIPTION, FLEET_STATE,
                                  LATCHED_QOS, ODOM, REWARD_DESCRIPTION, WRENCH,
                                  is_fleet_namespace, ns_to_stamp)
from quad_rl.ros.runtime import run_node
from quad_rl.ros.scene import OBSERVER_QOS, Fleet, SceneConfig, Vehicle, serve_sampled

MARKERS = 'markers'
VEHICLE, TARGET, DISTURBANCE = 0, 1, 2  # marker ids within a namespace


@dataclasses.dataclass
class MarkersConfig:
    """What the markers node publishes beside the markers."""

    vehicle_odom: bool = field(True, 'Publish each fleet vehicle\'s sampled state as '
                               'nav_msgs/Odometry on quad_<n>/odom beside the fleet\'s '
                               'namespace (/fleet_0 -> /quad_3/odom), at rate_hz.')


class MarkersNode(ConfigNode):
    """Subscribes to each namespace's odom, wrench and reward description and publishes the
    markers of the namespaces whose state is new after each sampling round."""

    def __init__(self, **kwargs):
        super().__init__('markers', **kwargs)
        self.cfg = declare_config(self, SceneConfig, read_only=True)
        self.markers_cfg = declare_config(self, MarkersConfig, read_only=True)
        reject_unknown_parameters(self)
        self.subs = []
        # Per fleet vehicle (fleet namespace, '/quad_<n>'): its odom publisher and encoder.
        self._odom: dict[tuple[str, str], tuple] = {}
        self._vehicles: dict[str, Vehicle] = {}
        self._fleets: dict[str, Fleet] = {}
        self._shown: dict[str, int] = {}  # stamp of the state last published, per vehicle
        for ns in self.cfg.namespaces:
            ns = ns.rstrip('/')
            if is_fleet_namespace(ns):
                fleet = self._fleets[ns] = Fleet()
                topics = ((FLEET_STATE, MultiDOFJointState, fleet.take_state, OBSERVER_QOS),
                          (FLEET_DISTURBANCE, MultiDOFJointState, fleet.take_disturbance,
                           OBSERVER_QOS),
                          (FLEET_REWARD_DESCRIPTION, String, fleet.take_description,
                           LATCHED_QOS))
            else:
                vehicle = self._vehicles[ns] = Vehicle()
                topics = ((ODOM, Odometry, vehicle.take_odom, OBSERVER_QOS),
                          (WRENCH, WrenchStamped, vehicle.take_wrench, OBSERVER_QOS),
                          (REWARD_DESCRIPTION, String, vehicle.take_description, LATCHED_QOS))
            for rel, msg_type, take, qos in topics:
                self.subs.append(self.create_subscription(msg_type, f'{ns}/{rel}', take, qos,
                                                          raw=True))
        self._pub = self.create_publisher(MarkerArray, MARKERS, 10)
        self.get_logger().info(f'markers of {", ".join(self.cfg.namespaces)} on '
                               f'{self._pub.topic_name} at {self.cfg.rate_hz:g} Hz')

    def publish_new(self) -> None:
        """One MarkerArray with the markers of every namespace that has a new state (and the
        odom of each fleet vehicle with one)."""
        markers = []
        shown = [(None, ns, vehicle) for ns, vehicle in self._vehicles.items()] + [
            (fleet_ns, ns, vehicle) for fleet_ns, fleet in self._fleets.items()
            for ns, vehicle in fleet.vehicles.items()]
        for fleet_ns, ns, vehicle in shown:
            if vehicle.stamp_ns != self._shown.get(ns, -1):
                self._shown[ns] = vehicle.stamp_ns
                markers += self.markers_of(ns, vehicle)
                if fleet_ns is not None and self.markers_cfg.vehicle_odom:
                    self.publish_odom(fleet_ns, ns, vehicle)
        if markers:
            self._pub.publish(MarkerArray(markers=markers))

    def publish_odom(self, fleet_ns: str, ns: str, vehicle: Vehicle) -> None:
        """A fleet vehicle's state as Odometry on its own node set's topic."""
        if (fleet_ns, ns) not in self._odom:
            topic = f'{fleet_ns.rsplit("/", 1)[0]}{ns}/{ODOM}'
            self._odom[fleet_ns, ns] = (self.create_publisher(Odometry, topic, 10),
                                        OdometryEncoder(vehicle.frame, f'{ns[1:]}/base_link'))
        pub, encoder = self._odom[fleet_ns, ns]
        pub.publish(encoder.encode(vehicle.stamp_ns, vehicle.pose, vehicle.twist))

    def markers_of(self, ns: str, vehicle: Vehicle) -> list[Marker]:
        def marker(kind: int, shape: int, rgba, position, orientation=(0.0, 0.0, 0.0, 1.0),
                   scale=(0.0, 0.0, 0.0)) -> Marker:
            m = Marker(ns=ns.lstrip('/'), id=kind, type=shape, action=Marker.ADD)
            m.header.frame_id = vehicle.frame
            m.header.stamp = ns_to_stamp(vehicle.stamp_ns)
            p, q, s, c = m.pose.position, m.pose.orientation, m.scale, m.color
            p.x, p.y, p.z = map(float, position)
            q.x, q.y, q.z, q.w = orientation
            s.x, s.y, s.z = scale
            c.r, c.g, c.b, c.a = rgba
            return m
        out = [marker(VEHICLE, Marker.CUBE, (0.2, 0.5, 0.9, 1.0), vehicle.pose[:3],
                      vehicle.pose[3:], (0.09, 0.09, 0.025))]
        if vehicle.target is not None:
            out.append(marker(TARGET, Marker.SPHERE, (0.1, 0.8, 0.2, 0.8), vehicle.target,
                              scale=(0.05, 0.05, 0.05)))
        arrow = vehicle.arrow(self.cfg.arrow_m_per_n)
        if arrow is None:
            gone = marker(DISTURBANCE, Marker.ARROW, (0.0, 0.0, 0.0, 0.0), vehicle.pose[:3])
            gone.action = Marker.DELETE
            out.append(gone)
        else:  # an arrow's pose: its tail and +x along it; scale: length, shaft, head
            length, orientation = arrow
            out.append(marker(DISTURBANCE, Marker.ARROW, (0.9, 0.3, 0.1, 1.0),
                              vehicle.pose[:3], orientation, (length, 0.01, 0.025)))
        return out


def serve(node: MarkersNode, stop) -> None:
    serve_sampled(node, stop, after_round=node.publish_new)


def main(args=None):
    sys.exit(run_node(MarkersNode, args, serve=serve))
