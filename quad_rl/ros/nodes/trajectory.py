"""A node that records the state stream (sim time and position) of a flight: the odom of one
vehicle, or the fleet/state of a fleet."""

from __future__ import annotations

import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import MultiDOFJointState

from quad_rl.ros.protocol import FLEET_STATE, LOOP_SUB_QOS, ODOM, FleetLayout, stamp_ns


class TrajectoryRecorder(Node):
    """Collects (sim time s, x, y, z) rows, or with ``fleet`` (its layout) (sim time s, x, y, z
    of each vehicle in order) rows of the fleet's whole states; ``done`` completes after
    ``expected`` states."""

    def __init__(self, expected: int, fleet: FleetLayout | None = None, **kwargs):
        super().__init__('trajectory_recorder', **kwargs)
        self.expected = expected
        self.rows: list[tuple[float, ...]] = []
        self.arrival_s: list[float] = []  # monotonic wall time each state arrived
        self.done = Future()
        self._fleet = fleet
        if fleet is None:
            self._sub = self.create_subscription(Odometry, ODOM, self._on_odom, LOOP_SUB_QOS)
        else:
            self._sub = self.create_subscription(MultiDOFJointState, FLEET_STATE,
                                                 self._on_fleet_state, LOOP_SUB_QOS, raw=True)

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self._take(stamp_ns(msg.header.stamp), [p.x, p.y, p.z])

    def _on_fleet_state(self, data: bytes) -> None:
        t, indices, poses, _ = self._fleet.decode_state(data)
        if len(indices) == self._fleet.count:  # a step or a reset of the whole fleet
            self._take(t, poses[np.argsort(indices), :3].ravel().tolist())

    def _take(self, t_ns: int, positions: list[float]) -> None:
        self.arrival_s.append(time.monotonic())
        self.rows.append((t_ns * 1e-9, *positions))
        if len(self.rows) >= self.expected and not self.done.done():
            self.done.set_result(len(self.rows))

    def publisher_count(self) -> int:
        return self._sub.get_publisher_count()

    def steps_per_s(self) -> float:
        """Lockstep rate seen by this observer, first to last state."""
        return (len(self.arrival_s) - 1) / (self.arrival_s[-1] - self.arrival_s[0])

    def array(self) -> np.ndarray:
        width = 1 + 3 * (1 if self._fleet is None else self._fleet.count)
        return np.array(self.rows).reshape(-1, width)
