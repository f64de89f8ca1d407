"""The fleet node set: one simulator, one reward node and one disturbance node for K vehicles,
each step of the whole fleet one message per hop (docs/design.md §2, the fleet protocol).

* ``fleet_simulator`` steps K Crazyflies (each its own PyBullet client) on one
  ``fleet/rotor_cmd`` stamped with the fleet's current state, and publishes the next state of
  every vehicle as one ``fleet/state``; ``fleet/reset`` starts the episodes of some vehicles,
  taking one control period of the fleet's sim time, and publishes their initial states only,
  after one ``fleet/episode`` record of those episodes (vehicles, episode numbers, seeds,
  start positions, the start stamp) for the bag's index.
* ``fleet_reward`` answers each ``fleet/state`` with one ``fleet/reward`` for the vehicles it
  lists; ``fleet/reward/reset`` starts the listed vehicles' evaluators afresh;
  ``fleet/reward/description`` (latched) says what the reward is, as ``reward/description``
  does for one vehicle.
* ``fleet_disturbance`` answers each ``fleet/state`` with one ``fleet/disturbance`` (wrench
  and wind of the listed vehicles); ``fleet/disturbance/reset`` reseeds the listed vehicles'
  models with ``episode_seed(seed, episode)``.

Vehicle i of a fleet is vehicle ``first_vehicle + i`` of the graph, so K fleets' vehicles
are numbered as F K in-process envs and are seeded as those are.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, MultiDOFJointState
from std_msgs.msg import String

from quad_rl.config import ConfigError, episode_seed, field, require
from quad_rl.disturbances import DisturbanceInput
from quad_rl.sim.physics import QuadrotorSim, SimConfig
from quad_rl.control.reward import MultiPidReward, RewardConfig
from quad_rl.cdr import header_frame_id
from quad_rl.ros.nodes.disturbance import DisturbanceNode, build_from_parameters
from quad_rl.ros.params import ConfigNode, declare_config, reject_unknown_parameters
from quad_rl.ros.protocol import (CLOCK, FLEET_COMMAND, FLEET_DISTURBANCE, FLEET_DISTURBANCE_RESET,
                                  FLEET_EPISODE, FLEET_RESET, FLEET_REWARD,
                                  FLEET_REWARD_DESCRIPTION, FLEET_REWARD_RESET, FLEET_STATE,
                                  LATCHED_QOS, LOOP_QOS, LOOP_SUB_QOS, FleetLayout, answer_reset,
                                  parse_fleet_reset, reward_record, screen_fleet_state, state_of,
                                  ticks_to_ns, ticks_to_stamp)
from quad_rl.ros.runtime import (Complaints, one_torch_thread, run_node,
                                 wait_for_known_subscribers, wall_timer)

FLEET_PARAMS = ('vehicles', 'first_vehicle')


@dataclasses.dataclass
class FleetConfig:
    """Which vehicles a fleet node serves (the same on its three nodes), fixed at start."""

    vehicles: int = field(1, low=1, doc='Vehicles in the fleet (K).')
    first_vehicle: int = field(0, low=0, doc='Graph index of the fleet\'s first vehicle: vehicle '
                               'i is quad_<first_vehicle + i>, body frame '
                               'quad_<first_vehicle + i>/base_link.')

    def validate(self) -> None:
        for name in FLEET_PARAMS:
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool)
                    and value >= (1 if name == 'vehicles' else 0), name, value,
                    'an integer >= 1' if name == 'vehicles' else 'an integer >= 0')


@dataclasses.dataclass
class FleetSimulatorConfig:
    """Parameters of the fleet simulator beyond the physics and the fleet."""

    wait_for_disturbance: bool = field(False, 'Step only once fleet/disturbance has answered '
                                       'every vehicle\'s newest state.')
    state_subscribers: int = field(0, low=0, doc='At a reset, wait (up to 2 s) until '
                                   'fleet/state has this many matched subscribers.')
    publish_clock: bool = field(True, 'Publish sim time on /clock (one clock per graph).')
    world_frame: str = field('world', 'The fixed frame of the poses.')

    def validate(self) -> None:
        require(isinstance(self.state_subscribers, int) and self.state_subscribers >= 0,
                'state_subscribers', self.state_subscribers, 'an integer >= 0')
        require(isinstance(self.world_frame, str) and self.world_frame != ''
                and not self.world_frame.startswith('/'), 'world_frame', self.world_frame,
                'a frame id such as world or map (not empty, no leading /)')


class FleetSimulatorNode(ConfigNode):
    """K vehicles in lockstep: see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        self.complaints = Complaints(self)
        self.cfg = declare_config(self, SimConfig, read_only=True)
        self.fleet = declare_config(self, FleetConfig, read_only=True)
        self.node_cfg = declare_config(self, FleetSimulatorConfig, read_only=True)
        reject_unknown_parameters(self)
        k = self.fleet.vehicles
        self.layout = FleetLayout(self.fleet.first_vehicle, k, self.node_cfg.world_frame)
        self.sims = [QuadrotorSim(self.cfg) for _ in range(k)]
        self._tick = 0
        self._started = np.zeros(k, bool)
        self._state_ns = np.full(k, -1, np.int64)  # the stamp of each vehicle's newest state
        self._command: list | None = None
        self._disturbance: list = [None] * k  # (stamp, force, torque, wind) per vehicle
        self._state_pub = self.create_publisher(MultiDOFJointState, FLEET_STATE, LOOP_QOS)
        self._episode_pub = self.create_publisher(String, FLEET_EPISODE, LOOP_QOS)
        self._clock_pub = (self.create_publisher(Clock, CLOCK, LOOP_QOS)
                           if self.node_cfg.publish_clock else None)
        self._clock_msg = Clock()
        self.create_subscription(JointState, FLEET_COMMAND, self._on_command, LOOP_SUB_QOS,
                                 raw=True)
        if self.node_cfg.wait_for_disturbance:
            self.create_subscription(MultiDOFJointState, FLEET_DISTURBANCE, self._on_disturbance,
                                     LOOP_SUB_QOS, raw=True)
        self.create_service(SetParameters, FLEET_RESET, self._on_reset)
        self.get_logger().info(
            f'fleet simulator ready: {k} vehicles ({self.layout.vehicles[0]} .. '
            f'{self.layout.vehicles[-1]}), {self.cfg.pyb_freq_hz} Hz physics, '
            f'{self.cfg.ctrl_freq_hz} Hz control, '
            f'wait_for_disturbance={self.node_cfg.wait_for_disturbance}')

    def _now(self) -> int:
        return ticks_to_ns(self._tick, self.cfg.pyb_freq_hz)

    def _on_reset(self, request, response):
        try:
            values = parse_fleet_reset(request, self.fleet.vehicles, positions=True)
            positions = values.get('position_m', [None] * len(values['vehicles']))
            for position in positions:
                if position is not None and not all(isinstance(x, (int, float))
                                                    and math.isfinite(x) for x in position):
                    raise ConfigError(f'reset parameter position_m={position!r} is invalid: '
                                      'expected 3 finite numbers per vehicle')
        except ConfigError as exc:
            return answer_reset(self, response, exc)
        vehicles = values['vehicles']
        states = []
        for v, seed, position in zip(vehicles, values['seed'], positions):
            start = {} if position is None else {'position_m': position}
            states.append(self.sims[v].reset(seed=seed, **start))
        if 'after_stamp_ns' in values:  # restarted: the first tick at or after it
            after = values['after_stamp_ns']
            self._tick = max(self._tick, -(-after * self.cfg.pyb_freq_hz // 1_000_000_000))
        self._tick += self.cfg.substeps
        now = self._now()
        self._started[vehicles] = True
        self._state_ns[vehicles] = now
        self._command = None
        wait_for_known_subscribers(self, (self._state_pub, self._episode_pub),
                                   at_least={self._state_pub: self.node_cfg.state_subscribers})
        self._episode_pub.publish(String(data=json.dumps({
            'vehicles': [self.layout.vehicles[v] for v in vehicles],
            'episode': values['episode'], 'seed': values['seed'], 'start_stamp_ns': now,
            'position_m': [s.position_m.tolist() for s in states]})))
        self._publish(vehicles, states)
        return answer_reset(self, response)

    def _on_command(self, data) -> None:
        now = self._now()
        try:
            t, rad_s = self.layout.decode_command(data)
        except ValueError as exc:
            self.complaints.error(f'{FLEET_COMMAND} rejected: {exc}')
            return
        if not self._started.all():
            self.complaints.warning(f'{FLEET_COMMAND} before every vehicle was reset: ignored')
            return
        if t != now:
            kind = 'stale' if t < now else 'early'
            self.complaints.warning(f'{kind} {FLEET_COMMAND}: header.stamp={t * 1e-9:.9f} s, '
                                    f'but the fleet is at t={now * 1e-9:.9f} s: ignored')
            return
        try:
            self._command = [sim.check_command(r) for sim, r in zip(self.sims, rad_s)]
        except ValueError as exc:
            self.complaints.error(f'{FLEET_COMMAND} for t={t * 1e-9:.6f} s rejected: {exc}')
            return
        self._try_step()

    def _on_disturbance(self, data) -> None:
        try:
            t, indices, wrenches, winds = self.layout.decode_disturbance(data)
        except ValueError as exc:
            self.complaints.error(f'{FLEET_DISTURBANCE} rejected: {exc}')
            return
        if not (np.isfinite(wrenches).all() and np.isfinite(winds).all()):
            self.complaints.error(f'{FLEET_DISTURBANCE} for t={t * 1e-9:.6f} s rejected: '
                                  'expected finite forces, torques and winds')
            return
        for row, v in enumerate(indices):
            if t >= self._state_ns[v]:
                self._disturbance[v] = (t, wrenches[row, :3], wrenches[row, 3:], winds[row])
        self._try_step()

    def _try_step(self) -> None:
        if self._command is None:
            return
        if self.node_cfg.wait_for_disturbance:
            if any(d is None or d[0] != t for d, t in zip(self._disturbance, self._state_ns)):
                return
            for sim, (_, force, torque, wind) in zip(self.sims, self._disturbance):
                sim.set_disturbance(force_n=force, torque_nm=torque, wind_mps=wind)
        commands, self._command = self._command, None
        states = [sim.advance(c) for sim, c in zip(self.sims, commands)]
        self._tick += self.cfg.substeps
        self._state_ns[:] = self._now()
        self._publish(range(len(states)), states)

    def _publish(self, indices, states) -> None:
        poses = np.array([np.concatenate([s.position_m, s.quaternion_xyzw]) for s in states])
        twists = np.array([np.concatenate([s.velocity_body_mps, s.angular_velocity_rad_s])
                           for s in states])
        self._state_pub.publish(self.layout.encode_state(self._now(), list(indices), poses,
                                                         twists))
        if self._clock_pub is not None:
            self._clock_msg.clock = ticks_to_stamp(self._tick, self.cfg.pyb_freq_hz)
            self._clock_pub.publish(self._clock_msg)

    def destroy_node(self):
        for sim in self.sims:
            sim.close()
        return super().destroy_node()


@dataclasses.dataclass
class FleetRewardConfig:
    """Parameters of the fleet reward node beyond the reward and the fleet."""

    reward_subscribers: int = field(0, low=0, doc='At a reset, wait (up to 2 s) until '
                                    'fleet/reward has this many matched subscribers.')

    def validate(self) -> None:
        require(isinstance(self.reward_subscribers, int) and self.reward_subscribers >= 0,
                'reward_subscribers', self.reward_subscribers, 'an integer >= 0')


class FleetRewardNode(ConfigNode):
    """The reward of each vehicle a fleet state lists: see the module docstring. Each vehicle
    has its own evaluators (and, in learned mode, its own attention), as each in-process env
    has: the attention over a batch is not the attention of one vehicle to the last bit."""

    def __init__(self, **kwargs):
        super().__init__('reward', **kwargs)
        self.complaints = Complaints(self)
        self.cfg = declare_config(self, RewardConfig, read_only=True)
        self.fleet = declare_config(self, FleetConfig, read_only=True)
        self.node_cfg = declare_config(self, FleetRewardConfig, read_only=True)
        reject_unknown_parameters(self)
        self.layout = FleetLayout(self.fleet.first_vehicle, self.fleet.vehicles)
        self.rewards = [MultiPidReward(self.cfg) for _ in range(self.fleet.vehicles)]
        self._last_ns = 0  # every state is after it: a reset takes one control period
        self._reward_pub = self.create_publisher(JointState, FLEET_REWARD, LOOP_QOS)
        self._description_pub = self.create_publisher(String, FLEET_REWARD_DESCRIPTION,
                                                      LATCHED_QOS)
        self._description_pub.publish(String(data=json.dumps(
            dict(self.rewards[0].describe(), vehicles=self.layout.vehicles))))
        self._state_sub = self.create_subscription(MultiDOFJointState, FLEET_STATE,
                                                   self._on_state, LOOP_SUB_QOS, raw=True)
        self._match_timer = wall_timer(self, 0.02, self._offer_reset)
        self.get_logger().info(f'fleet reward ready: {self.fleet.vehicles} vehicles, '
                               f'mode={self.cfg.mode}')

    def _offer_reset(self) -> None:
        if self._state_sub.get_publisher_count() > 0:
            self._match_timer.cancel()
            self.create_service(SetParameters, FLEET_REWARD_RESET, self._on_reset)

    def _on_reset(self, request, response):
        try:
            values = parse_fleet_reset(request, self.fleet.vehicles)
        except ConfigError as exc:
            return answer_reset(self, response, exc)
        for v in values['vehicles']:
            self.rewards[v].reset()
        wait_for_known_subscribers(self, (self._reward_pub,),
                                   at_least={self._reward_pub: self.node_cfg.reward_subscribers})
        return answer_reset(self, response)

    def _on_state(self, data) -> None:
        got = screen_fleet_state(self.complaints, self.layout, data, self._last_ns, 'no reward')
        if got is None:
            return
        t, indices, poses, _ = got
        self._last_ns = t
        try:
            records = [reward_record(self.rewards[v].step(poses[row, :3]))
                       for row, v in enumerate(indices)]
        except (ValueError, FloatingPointError) as exc:
            self.complaints.error(f'no reward for {FLEET_STATE} at t={t * 1e-9:.6f} s: {exc}')
            return
        self._reward_pub.publish(self.layout.encode_reward(t, indices, records))


class FleetDisturbanceNode(DisturbanceNode):
    """The disturbance of each vehicle a fleet state lists: the disturbance node's models and
    parameters, one composition per vehicle, each stepped on its own vehicle's episode time
    (the count of its states since its reset, times dt)."""

    def _wire(self) -> None:
        k = self.get_parameter('vehicles').value if self.has_parameter('vehicles') else None
        first = (self.get_parameter('first_vehicle').value if self.has_parameter('first_vehicle')
                 else None)
        for name, value, low in (('vehicles', k, 1), ('first_vehicle', first, 0)):
            if value is None:
                self.declare_parameter(name, low, ParameterDescriptor(
                    description=FleetConfig.__dataclass_fields__[name].metadata.get('doc', ''),
                    read_only=True))
        self.fleet = FleetConfig(vehicles=self.get_parameter('vehicles').value,
                                 first_vehicle=self.get_parameter('first_vehicle').value)
        self.fleet.validate()
        self.models = [self.disturbance] + [build_from_parameters(self._parameter_values())[1]
                                            for _ in range(self.fleet.vehicles - 1)]
        for model in self.models:
            model.reset(episode_seed(self.config.seed, 0))
        self._steps = np.zeros(self.fleet.vehicles, np.int64)
        self._layouts: dict[str, FleetLayout] = {}
        self._pub = self.create_publisher(MultiDOFJointState, FLEET_DISTURBANCE, LOOP_QOS)
        self._state_sub = self.create_subscription(MultiDOFJointState, FLEET_STATE,
                                                   self._on_state, LOOP_SUB_QOS, raw=True)

    def _parameter_values(self) -> dict:
        return {k: v for k, v in super()._parameter_values().items() if k not in FLEET_PARAMS}

    def _offer_reset(self) -> None:
        if self._state_sub.get_publisher_count() > 0 and self._pub.get_subscription_count() > 0:
            self._match_timer.cancel()
            self.create_service(SetParameters, FLEET_DISTURBANCE_RESET, self._on_reset)

    def _on_set_parameters(self, params) -> SetParametersResult:
        return SetParametersResult(successful=False, reason='a fleet\'s disturbance parameters '
                                   'are fixed at start')

    def _on_reset(self, request, response):
        try:
            values = parse_fleet_reset(request, self.fleet.vehicles)
        except ConfigError as exc:
            return answer_reset(self, response, exc)
        for v, seed, episode in zip(values['vehicles'], values['seed'], values['episode']):
            self.models[v].reset(episode_seed(seed, episode))
            self._steps[v] = 0
        wait_for_known_subscribers(self, (self._pub,))
        return answer_reset(self, response)

    def _layout(self, data) -> FleetLayout:
        """The fleet's layout in the frame of the states it answers (the simulator's)."""
        frame = header_frame_id(data, FLEET_STATE)
        layout = self._layouts.get(frame)
        if layout is None:
            layout = self._layouts[frame] = FleetLayout(self.fleet.first_vehicle,
                                                        self.fleet.vehicles, frame)
        return layout

    def _on_state(self, data) -> None:
        try:
            layout = self._layout(data)
        except ValueError as exc:
            self.complaints.error(f'{FLEET_STATE} rejected: {exc}: no disturbance')
            return
        got = screen_fleet_state(self.complaints, layout, data, self._last_ns,
                                 'no disturbance')
        if got is None:
            return
        t, indices, poses, twists = got
        self._last_ns = t
        wrenches, winds = np.zeros((len(indices), 6)), np.zeros((len(indices), 3))
        for row, v in enumerate(indices):
            state = state_of(poses[row], twists[row])
            wrenches[row, :3], winds[row] = self.models[v].step(
                self._steps[v] * self.dt_s, DisturbanceInput(state.position_m,
                                                             state.velocity_mps))
            self._steps[v] += 1
        self._pub.publish(layout.encode_disturbance(t, indices, wrenches, winds))


def simulator_main(args=None):
    sys.exit(run_node(FleetSimulatorNode, args))


def reward_main(args=None):
    sys.exit(run_node(lambda: one_torch_thread(FleetRewardNode()), args))


def disturbance_main(args=None):
    sys.exit(run_node(FleetDisturbanceNode, args))
