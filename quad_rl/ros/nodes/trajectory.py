"""A node that records the odom stream (sim time and position) of a flight."""

from __future__ import annotations

import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.task import Future

from quad_rl.ros.protocol import LOOP_SUB_QOS, ODOM, stamp_ns


class TrajectoryRecorder(Node):
    """Collects (sim time s, x, y, z) rows; ``done`` completes after ``expected`` states."""

    def __init__(self, expected: int, **kwargs):
        super().__init__('trajectory_recorder', **kwargs)
        self.expected = expected
        self.rows: list[tuple[float, float, float, float]] = []
        self.arrival_s: list[float] = []  # monotonic wall time each state arrived
        self.done = Future()
        self._sub = self.create_subscription(Odometry, ODOM, self._on_odom, LOOP_SUB_QOS)

    def _on_odom(self, msg: Odometry) -> None:
        self.arrival_s.append(time.monotonic())
        p = msg.pose.pose.position
        self.rows.append((stamp_ns(msg.header.stamp) * 1e-9, p.x, p.y, p.z))
        if len(self.rows) >= self.expected and not self.done.done():
            self.done.set_result(len(self.rows))

    def publisher_count(self) -> int:
        return self._sub.get_publisher_count()

    def steps_per_s(self) -> float:
        """Lockstep rate seen by this observer, first to last state."""
        return (len(self.arrival_s) - 1) / (self.arrival_s[-1] - self.arrival_s[0])

    def array(self) -> np.ndarray:
        return np.array(self.rows).reshape(-1, 4)
