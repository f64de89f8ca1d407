"""controller node: flies the simulator over the topics with the cascaded PID controller (or
a trained policy), driving the episodes (reset, then one rotor command per state): the one
vehicle of a simulator, or with ``fleet_vehicles`` every vehicle of a fleet simulator."""

from __future__ import annotations

import dataclasses
import sys
import time

from rclpy.task import Future

from quad_rl.config import field, require
from quad_rl.sim.physics import SimConfig
from quad_rl.control.pid_control import CascadedPid, PidConfig
from quad_rl.control.pilot import OnnxPilot, PolicyPilot
from quad_rl.ros.params import (ConfigNode, declare_config, reject_unknown_parameters,
                                runtime_parameters)
from quad_rl.ros.protocol import (DISTURBANCE_RESET, FLEET_DISTURBANCE_RESET,
                                  FLEET_REWARD_RESET, REWARD_RESET, FleetClient, FleetLayout,
                                  LockstepClient, state_of)
from quad_rl.ros.runtime import run_node, wait_for_known_subscribers, wall_timer

# A reset call with no answer after RESET_ANSWER_S s is made again, RESET_ATTEMPTS in all.
RESET_ANSWER_S = 3.0
RESET_ATTEMPTS = 3
# The vehicle constants the controller's model needs, declared from SimConfig.
VEHICLE_PARAMS = ('mass_kg', 'kf', 'gravity_mps2', 'pyb_freq_hz', 'ctrl_freq_hz')


@dataclasses.dataclass
class EpisodeConfig:
    """How the controller drives episodes."""

    episodes: int = field(1, low=0,
                          doc='Episodes to fly, then exit (0 = fly forever).')
    episode_steps: int = field(240, low=1,
                               doc='Control steps per episode (240 = 8 s at 30 Hz).')
    seed: int = field(0, low=0,
                      doc='Run seed; episode i resets the simulator with seed + i.')
    peer_timeout_s: float = field(10.0, 'How long to wait for the simulator to appear, s.')
    reset_disturbance: bool = field(False, 'Also reset the disturbance node '
                                    '(disturbance/reset) at each episode start.')
    reset_reward: bool = field(False, 'Also reset the reward node (reward/reset) at each '
                               'episode start.')
    command_subscribers: int = field(1, low=1,
                                     doc='Start only once rotor_cmd has this many matched '
                                         'subscribers (2 = the simulator and a recorder).')
    policy_run: str = field('', 'A run folder of quad-rl train: fly its trained policy '
                            'instead of the PID controller (empty = PID).')
    policy_onnx: str = field('', 'A policy.onnx of quad-rl export (its policy.json beside it): '
                             'fly it with onnxruntime, no torch or SB3 (empty = PID).')
    real_time_factor: float = field(0.0, 'Pace the flight for watching: sim time runs at '
                                    'this many times wall time (1.0 = real time; 0 = as fast '
                                    'as the loop goes).', low=0.0)
    fleet_vehicles: int = field(0, low=0, doc='0: fly the one vehicle of the simulator in this '
                                'namespace (odom, rotor_cmd, reset); K >= 1: fly the K vehicles '
                                'of the fleet simulator in this namespace (fleet/state, '
                                'fleet/rotor_cmd, fleet/reset), vehicle i started as the '
                                'one-vehicle controller with seed + first_vehicle + i starts '
                                'it.')
    first_vehicle: int = field(0, low=0, doc='With fleet_vehicles: the graph index of the '
                               'fleet\'s first vehicle (the fleet simulator\'s first_vehicle).')

    def validate(self) -> None:
        require(self.episodes >= 0, 'episodes', self.episodes, 'an integer >= 0')
        require(self.episode_steps > 0, 'episode_steps', self.episode_steps, 'an integer > 0')
        require(self.seed >= 0, 'seed', self.seed, 'an integer >= 0')
        require(self.peer_timeout_s > 0, 'peer_timeout_s', self.peer_timeout_s, 'a value > 0')
        require(self.real_time_factor >= 0, 'real_time_factor', self.real_time_factor,
                'a value >= 0')
        for name in ('fleet_vehicles', 'first_vehicle'):
            require(getattr(self, name) >= 0, name, getattr(self, name), 'an integer >= 0')
        require(self.command_subscribers >= 1, 'command_subscribers', self.command_subscribers,
                'an integer >= 1')
        require(not (self.policy_run and self.policy_onnx), 'policy_onnx', self.policy_onnx,
                'empty when policy_run is set (one policy at a time)')


class ControllerNode(ConfigNode):
    """Waits until the simulator's odom, rotor_cmd and reset endpoints are matched, then for
    each episode: resets the controller, resets the peers and the simulator
    (:class:`LockstepClient`) and answers every new state on ``odom`` with a rotor command
    stamped with that state's time; with ``fleet_vehicles`` the same over the fleet protocol
    (:class:`FleetClient`), one pilot per vehicle and one command for the fleet. Changes of
    the PID and vehicle parameters apply from the next episode; the episode parameters are
    read-only."""

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        self.pid_cfg = declare_config(self, PidConfig)
        self.episode_cfg = declare_config(self, EpisodeConfig, read_only=True)
        self.vehicle = declare_config(self, SimConfig, only=VEHICLE_PARAMS)
        reject_unknown_parameters(self)
        self._changed: dict = {}
        runtime_parameters(self, [PidConfig, SimConfig], self._changed.update)
        fleet = self.episode_cfg.fleet_vehicles
        self.pilots = [self._pilot() for _ in range(max(fleet, 1))]
        if self.episode_cfg.policy_run:
            self.get_logger().info(f'flying the {self.pilots[0].cfg.algo.upper()} policy of '
                                   f'{self.episode_cfg.policy_run}')
        elif self.episode_cfg.policy_onnx:
            self.get_logger().info(f'flying the {self.pilots[0].meta["algo"].upper()} policy '
                                   f'{self.episode_cfg.policy_onnx} with onnxruntime')
        self.done = Future()
        self.exit_status = 0
        self._episode = 0
        self._steps = 0
        self._last_stamp = 0  # every state is after it: a reset takes one control period
        self._active = False
        self._paced_from: tuple[int, float] | None = None  # (first stamp ns, its wall time)
        # Peers reset before the simulator, so they see its initial state as the new episode's.
        resets = (FLEET_REWARD_RESET, FLEET_DISTURBANCE_RESET) if fleet else (
            REWARD_RESET, DISTURBANCE_RESET)
        peers = [name for name, on in zip(resets, (self.episode_cfg.reset_reward,
                                                   self.episode_cfg.reset_disturbance)) if on]
        links = dict(peer_resets=peers, command_subscribers=self.episode_cfg.command_subscribers,
                     answer_s=RESET_ANSWER_S, attempts=RESET_ATTEMPTS)
        if fleet:
            self.client = FleetClient(self, FleetLayout(self.episode_cfg.first_vehicle, fleet),
                                      self._on_states, **links)
        else:
            self.client = LockstepClient(
                self, lambda t, pose, twist: self._on_states(t, [pose], [twist]), **links)
        self._started = time.monotonic()
        self._peer_timer = wall_timer(self, 0.02, self._wait_for_peers)

    def _pilot(self):
        """A pilot for one vehicle: the policy asked for, else the cascaded PID."""
        if self.episode_cfg.policy_run:
            return PolicyPilot(self.episode_cfg.policy_run)
        if self.episode_cfg.policy_onnx:
            return OnnxPilot(self.episode_cfg.policy_onnx)
        return CascadedPid(self.pid_cfg, self.vehicle)

    def _wait_for_peers(self) -> None:
        missing = self.client.missing()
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
        wait_for_known_subscribers(self, (self.client.cmd_pub,))
        if self._changed:  # gains, target or vehicle changed: a new PID from this episode
            self.pid_cfg = self._changed.pop(PidConfig, self.pid_cfg)
            self.vehicle = self._changed.pop(SimConfig, self.vehicle)
            if not (self.episode_cfg.policy_run or self.episode_cfg.policy_onnx):
                self.pilots = [self._pilot() for _ in self.pilots]
            self.get_logger().info(f'episode {self._episode}: parameters changed, target '
                                   f'{self.pid_cfg.target_position_m} m')
        for pilot in self.pilots:
            pilot.reset()
        self._steps = 0
        self._paced_from = None
        # Active before the simulator answers: its initial state may come first.
        self._active = True
        fields = {'seed': self.episode_cfg.seed, 'episode': self._episode}
        self.client.reset(fields, fields).add_done_callback(self._on_reset_done)

    def _on_reset_done(self, future) -> None:
        error = future.exception()
        if error is not None:
            self._active = False
            self.get_logger().error(str(error))
            self._finish(1)

    def _on_states(self, t: int, poses, twists) -> None:
        """A new state of every vehicle flown (one, or the fleet's in order)."""
        if not self._active or t <= self._last_stamp:
            return
        self._last_stamp = t
        if self._steps == self.episode_cfg.episode_steps:
            self._end_episode(poses)
            return
        commands = [pilot.compute(state_of(pose, twist))
                    for pilot, pose, twist in zip(self.pilots, poses, twists)]
        self._pace(t)
        self.client.command(commands if self.episode_cfg.fleet_vehicles else commands[0], t)
        self._steps += 1

    def _pace(self, t: int) -> None:
        """With a real_time_factor, hold the command until the wall time its stamp is due."""
        factor = self.episode_cfg.real_time_factor
        if not factor:
            return
        if self._paced_from is None:
            self._paced_from = (t, time.monotonic())
        first, wall = self._paced_from
        delay = wall + (t - first) * 1e-9 / factor - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def _end_episode(self, poses) -> None:
        self._active = False
        at = ', '.join(f'({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})' for p in poses)
        self.get_logger().info(f'episode {self._episode} done after {self._steps} steps at '
                               f'{at} m')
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
