"""What the live views of a running graph show, shared by the Foxglove viewer and the RViz
markers node: per namespace, the vehicle (the newest odom: its frames, stamp and pose), the
target (from ``reward/description``) and the disturbance force (the newest
``disturbance/wrench``); per fleet namespace (``/fleet_<j>``) the same for each vehicle its
``fleet/state`` lists, from ``fleet/state``, ``fleet/reward/description`` and
``fleet/disturbance``. Both are taken by sampling: ``rate_hz`` times a second each subscription's
newest message (best effort, depth 1), so what a view costs the loop does not grow with the
loop's rate."""

from __future__ import annotations

import copy
import dataclasses
import json
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import ReliabilityPolicy

from quad_rl.bags.topics import string_data, vehicle_namespace
from quad_rl.config import field, require
from quad_rl.cdr import decode_multi_dof, decode_odometry, decode_wrench
from quad_rl.ros.protocol import LOOP_QOS

# The loop's, but best effort and only the newest message: the loop's publishers never
# resend to (or wait for) a view, which takes what is there when it samples.
OBSERVER_QOS = copy.copy(LOOP_QOS)
OBSERVER_QOS.reliability = ReliabilityPolicy.BEST_EFFORT
OBSERVER_QOS.depth = 1


@dataclasses.dataclass
class SceneConfig:
    """Which namespaces a view shows, how often it samples them, and the arrow's scale."""

    namespaces: list = field(['/quad_0'], 'Namespaces of the simulator/reward pairs to show, '
                             'or of fleets (/fleet_<j>: each of their vehicles).')
    rate_hz: float = field(30.0, 'How often the newest message of each topic is taken and the '
                           'scene updated, per s of wall time.')
    arrow_m_per_n: float = field(2.0, 'Length of the disturbance arrow per newton, m.')

    def validate(self) -> None:
        require(len(self.namespaces) > 0 and all(isinstance(n, str) and n.startswith('/')
                                                 for n in self.namespaces),
                'namespaces', self.namespaces, 'a list of absolute namespaces like /quad_0')
        require(self.rate_hz > 0, 'rate_hz', self.rate_hz, 'a value > 0')
        require(self.arrow_m_per_n > 0, 'arrow_m_per_n', self.arrow_m_per_n, 'a value > 0')


@dataclasses.dataclass
class Vehicle:
    """One namespace's view: the newest state and the force and target it is shown with."""

    frame: str = ''              # odom's header.frame_id (the world frame)
    stamp_ns: int = -1           # -1: no state yet
    pose: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # x, y, z, qx, qy, qz, qw
    twist: tuple = (0.0,) * 6    # vx, vy, vz, wx, wy, wz in the body frame
    target: list | None = None   # None: no reward/description yet (nothing to show)
    force: tuple = (0.0, 0.0, 0.0)

    def take_odom(self, data: bytes) -> None:
        self.stamp_ns, self.frame, _, self.pose, self.twist = decode_odometry(data)

    def take_wrench(self, data: bytes) -> None:
        self.force = decode_wrench(data)[1]

    def take_description(self, data: bytes) -> None:
        params = json.loads(string_data(data)).get('parameters', {})
        if 'target_position_m' in params:
            self.target = list(params['target_position_m'])

    def arrow(self, m_per_n: float) -> tuple[float, tuple] | None:
        """(length m, orientation xyzw turning +x onto the force) of the disturbance arrow, or
        None for no force."""
        fx, fy, fz = self.force
        norm = (fx * fx + fy * fy + fz * fz) ** 0.5
        if norm == 0:
            return None
        return norm * m_per_n, x_onto((fx / norm, fy / norm, fz / norm))


@dataclasses.dataclass
class Fleet:
    """One fleet's view: a :class:`Vehicle` for each vehicle its states have listed, by name
    (``/quad_<n>``). A message that does not decode is not shown (it is not the fleet's)."""

    vehicles: dict = dataclasses.field(default_factory=dict)
    target: list | None = None

    def take_state(self, data: bytes) -> None:
        try:
            stamp, frame, names, arrays = decode_multi_dof(data, 'fleet/state')
        except ValueError:
            return
        twists = arrays['twist'].tolist() or [(0.0,) * 6] * len(names)
        for name, pose, twist in zip(names, arrays['transforms'].tolist(), twists):
            vehicle = self.vehicles.setdefault(vehicle_namespace(name),
                                               Vehicle(target=self.target))
            vehicle.stamp_ns, vehicle.frame = stamp, frame
            vehicle.pose, vehicle.twist = tuple(pose), tuple(twist)

    def take_disturbance(self, data: bytes) -> None:
        try:
            _, _, names, arrays = decode_multi_dof(data, 'fleet/disturbance')
        except ValueError:
            return
        for name, wrench in zip(names, arrays['wrench'].tolist()):
            vehicle = self.vehicles.get(vehicle_namespace(name))
            if vehicle is not None:
                vehicle.force = tuple(wrench[:3])

    def take_description(self, data: bytes) -> None:
        described = Vehicle()
        described.take_description(data)
        self.target = described.target
        for vehicle in self.vehicles.values():
            vehicle.target = self.target


def x_onto(u) -> tuple[float, float, float, float]:
    """The (x, y, z, w) quaternion that turns +x onto the unit vector ``u`` (an arrow points
    along +x of its pose): half-way between them, about x cross u."""
    w, x, y, z = 1.0 + u[0], 0.0, -u[2], u[1]
    scale = (w * w + y * y + z * z) ** 0.5
    if scale < 1e-9:  # u is -x: half a turn about z
        return 0.0, 0.0, 1.0, 0.0
    return x / scale, y / scale, z / scale, w / scale


def serve_sampled(node, stop, after_round=None) -> None:
    """``node.cfg.rate_hz`` times a second, run the callback of each of ``node.subs`` that
    holds a message (its newest), then ``after_round()``, then sleep; until ``stop()``
    (runtime.run_node: SIGINT or SIGTERM only ask the loop to stop)."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    period = 1.0 / node.cfg.rate_hz
    try:
        while node.context.ok() and not stop():
            started = time.monotonic()
            for _ in node.subs:
                executor.spin_once(timeout_sec=0.0)
            if after_round is not None:
                after_round()
            time.sleep(max(0.0, period - (time.monotonic() - started)))
    finally:
        executor.shutdown()
