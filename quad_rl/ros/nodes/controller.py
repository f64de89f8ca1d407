"""controller node: flies the simulator over the topics with the cascaded PID controller,
driving the episodes (reset, then one rotor command per state)."""

from __future__ import annotations

import dataclasses
import sys
import time

from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState

from quad_rl.config import field, require
from quad_rl.ros.protocol import LOOP_QOS, odometry_to_state, parameter, rotor_message, stamp_ns
from quad_rl.ros.params import declare_config, reject_unknown_parameters
from quad_rl.ros.runtime import run_node, wait_for_known_subscribers
from quad_rl.physics import SimConfig
from quad_rl.pid_control import CascadedPid, PidConfig

# The vehicle constants the controller's model needs, declared from SimConfig.
RESET_ANSWER_S = 3.0
RESET_ATTEMPTS = 3
VEHICLE_PARAMS = ('mass_kg', 'kf', 'gravity_mps2', 'pyb_freq_hz', 'ctrl_freq_hz')


@dataclasses.dataclass
class EpisodeConfig:
    """How the controller drives episodes."""

    episodes: int = field(1, 'Episodes to fly, then exit (0 = fly forever).')
    episode_steps: int = field(240, 'Control steps per episode (240 = 8 s at 30 Hz).')
    seed: int = field(0, 'Run seed; episode i resets the simulator with seed + i.')
    peer_timeout_s: float = field(10.0, 'How long to wait for the simulator to appear, s.')
    reset_disturbance: bool = field(False, 'Also reset the disturbance node '
                                    '(disturbance/reset) at each episode start.')
    reset_reward: bool = field(False, 'Also reset the reward node (reward/reset) at each '
                               'episode start.')
    command_subscribers: int = field(1, 'Start only once rotor_cmd has this many matched '
                                     'subscribers (2 = the simulator and a recorder).')
    policy_run: str = field('', 'A run folder of quad-rl train: fly its trained policy '
                            'instead of the PID controller (empty = PID).')

    def validate(self) -> None:
        require(self.episodes >= 0, 'episodes', self.episodes, 'an integer >= 0')
        require(self.episode_steps > 0, 'episode_steps', self.episode_steps, 'an integer > 0')
        require(self.seed >= 0, 'seed', self.seed, 'an integer >= 0')
        require(self.peer_timeout_s > 0, 'peer_timeout_s', self.peer_timeout_s, 'a value > 0')
        require(self.command_subscribers >= 1, 'command_subscribers', self.command_subscribers,
                'an integer >= 1')


class ControllerNode(Node):
    """Waits until the simulator's odom, rotor_cmd and reset endpoints are matched, then for
    each episode: resets the controller, calls ``reset`` and answers every new state on
    ``odom`` with a rotor command stamped with that state's time."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self.pid_cfg = declare_config(self, PidConfig)
        self.episode_cfg = declare_config(self, EpisodeConfig)
        self.vehicle = declare_config(self, SimConfig, only=VEHICLE_PARAMS)
        reject_unknown_parameters(self)
        if self.episode_cfg.policy_run:
            from quad_rl.pilot import PolicyPilot
            self.pilot = PolicyPilot(self.episode_cfg.policy_run)
            self.get_logger().info(f'flying the {self.pilot.cfg.algo.upper()} policy of '
                                   f'{self.episode_cfg.policy_run}')
        else:
            self.pilot = CascadedPid(self.pid_cfg, self.vehicle)
        self.done = Future()
        self.exit_status = 0
        self._episode = 0
        self._steps = 0
        self._last_stamp = -1
        self._active = False
        self._cmd = rotor_message([0.0] * 4, Odometry().header.stamp)
        self._cmd_pub = self.create_publisher(JointState, 'rotor_cmd', LOOP_QOS)
        self._odom_sub = self.create_subscription(Odometry, 'odom', self._on_odom, LOOP_QOS)
        self._reset_client = self.create_client(SetParameters, 'reset')
        # Peers reset before the simulator, so they see its initial state as the new episode's.
        self._peer_resets = [self.create_client(SetParameters, name) for name, on in (
            ('disturbance/reset', self.episode_cfg.reset_disturbance),
            ('reward/reset', self.episode_cfg.reset_reward)) if on]
        self._started = time.monotonic()
        self._peer_timer = self.create_timer(0.02, self._wait_for_peers)

    def _wait_for_peers(self) -> None:
        missing = [what for what, ok in (
            ('odom publisher', self._odom_sub.get_publisher_count() > 0),
            ('rotor_cmd subscriber(s)', self._cmd_pub.get_subscription_count()
             >= self.episode_cfg.command_subscribers),
            ('reset service', self._reset_client.service_is_ready()),
            *((f'{c.srv_name} service', c.service_is_ready()) for c in self._peer_resets))
            if not ok]
        if not missing:
            self._peer_timer.cancel()
            self._start_episode()
        elif time.monotonic() - self._started > self.episode_cfg.peer_timeout_s:
            self._peer_timer.cancel()
            self.get_logger().error(
                f'peers not found after {self.episode_cfg.peer_timeout_s} s: missing '
                f'{", ".join(missing)} (are those nodes running in this namespace and '
                'ROS_DOMAIN_ID?)')
            self._finish(1)

    def _start_episode(self) -> None:
        wait_for_known_subscribers(self, (self._cmd_pub,))
        self.pilot.reset()
        self._steps = 0
        self._reset_next(list(self._peer_resets) + [self._reset_client])

    def _reset_next(self, clients: list, attempt: int = 1) -> None:
        """Call the reset services one after the other, the simulator's last. A call that
        gets no answer within RESET_ANSWER_S is made again: Fast DDS can drop the answer to a
        client whose response reader it has not matched yet."""
        client = clients[0]
        request = SetParameters.Request(parameters=[
            parameter('seed', self.episode_cfg.seed), parameter('episode', self._episode)])
        if len(clients) == 1:
            self._active = True
        future = client.call_async(request)
        future.add_done_callback(lambda f: self._on_reset_done(f, client.srv_name, clients[1:]))

        def check() -> None:
            timer.cancel()
            self.destroy_timer(timer)
            if future.done():
                return
            client.remove_pending_request(future)
            if attempt >= RESET_ATTEMPTS:
                self.get_logger().error(f'{client.srv_name} did not answer {attempt} resets')
                self._finish(1)
                return
            self.get_logger().warning(f'{client.srv_name} did not answer within '
                                      f'{RESET_ANSWER_S} s: asking again')
            self._reset_next(clients, attempt + 1)
        timer = self.create_timer(RESET_ANSWER_S, check)

    def _on_reset_done(self, future, name: str, rest: list) -> None:
        if future.cancelled():
            return
        result = future.result().results[0]
        if not result.successful:
            self._active = False
            self.get_logger().error(f'{name} refused the reset: {result.reason}')
            self._finish(1)
        elif rest:
            self._reset_next(rest)

    def _on_odom(self, msg: Odometry) -> None:
        t = stamp_ns(msg.header.stamp)
        if not self._active or t <= self._last_stamp:
            return
        self._last_stamp = t
        if self._steps == self.episode_cfg.episode_steps:
            self._end_episode(msg)
            return
        rad_s = self.pilot.compute(odometry_to_state(msg))
        self._cmd_pub.publish(rotor_message(rad_s, msg.header.stamp, self._cmd))
        self._steps += 1

    def _end_episode(self, msg: Odometry) -> None:
        self._active = False
        p = msg.pose.pose.position
        self.get_logger().info(f'episode {self._episode} done after {self._steps} steps at '
                               f'({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m')
        self._episode += 1
        if self.episode_cfg.episodes and self._episode >= self.episode_cfg.episodes:
            self._finish(0)
        else:
            self._start_episode()

    def _finish(self, status: int) -> None:
        self.exit_status = status
        if not self.done.done():
            self.done.set_result(status)


def main(args=None):
    sys.exit(run_node(ControllerNode, args))
