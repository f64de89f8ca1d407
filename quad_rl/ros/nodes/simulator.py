"""simulator node: the PyBullet quadrotor stepped in lockstep, one control period per rotor
command stamped for the current step; publishes odom, rotor_speed and /clock."""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import numpy as np
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from quad_rl.config import ConfigError, episode_seed, field, require
from quad_rl.sim.physics import RPM_TO_RAD_S, QuadrotorSim, SimConfig
from quad_rl.ros.params import (ConfigNode, declare_config, reject_unknown_parameters,
                                runtime_parameters)
from quad_rl import cdr
from quad_rl.ros.protocol import (CLOCK, CONTINUE_FIELDS, EPISODE, EPISODE_FIELDS, LOOP_QOS,
                                  LOOP_SUB_QOS, ODOM, ROTOR_CMD, ROTOR_SPEED, SIM_RESET,
                                  START_FIELDS, WIND, WRENCH, answer_reset, decode_rotor_command,
                                  encode_state, parse_reset, rotor_encoder, stamp_ns, ticks_to_ns,
                                  ticks_to_stamp)
from quad_rl.ros.runtime import Complaints, run_node, wait_for_known_subscribers


@dataclasses.dataclass
class SimulatorNodeConfig:
    """Parameters of the simulator node beyond the physics."""

    wait_for_disturbance: bool = field(False, 'Step only once disturbance/wrench and '
                                       'disturbance/wind stamped for the step have arrived.')
    odom_subscribers: int = field(0, low=0,
                                  doc='At an episode start, wait (up to 2 s) until odom has this '
                                      'many matched subscribers, e.g. 2: the controller and an '
                                      'observer whose discovery of us may finish first.')
    publish_clock: bool = field(True, 'Publish sim time on /clock. A graph has one clock: with '
                                'several simulators (--n-envs), only /quad_0 publishes it.')
    world_frame: str = field('world', "odom's header.frame_id: the fixed frame the pose is in "
                             '(the body frame, child_frame_id, is <namespace>/base_link).')

    def validate(self) -> None:
        require(isinstance(self.odom_subscribers, int) and self.odom_subscribers >= 0,
                'odom_subscribers', self.odom_subscribers, 'an integer >= 0')
        require(isinstance(self.world_frame, str) and self.world_frame != ''
                and not self.world_frame.startswith('/'), 'world_frame', self.world_frame,
                'a frame id such as world or map (not empty, no leading /)')


def body_frame(namespace: str) -> str:
    """The vehicle's body frame in a namespace: ``quad_0/base_link`` under ``/quad_0``, plain
    ``base_link`` at the root (tf2 frame ids have no leading slash)."""
    return (namespace.strip('/') + '/base_link').lstrip('/')


class SimulatorNode(ConfigNode):
    """Lockstep protocol:

    * ``reset`` (rcl_interfaces/srv/SetParameters) starts an episode; optional parameters
      ``seed`` and ``episode`` (ints: the start is drawn with seed ``episode_seed(seed,
      episode)``), ``position_m``, ``rpy_rad``, ``velocity_mps``, ``angular_velocity_rad_s``
      (3 doubles each); for a simulator restarted in a running graph, ``after_stamp_ns``
      (int: sim time continues past it, as the peers expect newer states) and
      ``episode_number`` (int: this episode's number in the ``episode`` record, later ones
      count on from it). A reset takes one control period of sim time, so sim time never runs
      backwards and every state has its own stamp. The initial state is published on ``odom``,
      after ``episode`` (std_msgs/String, LOOP_QOS): JSON ``{"episode": resets before this
      one, "seed": the drawn seed or null, "start_stamp_ns": the initial state's stamp,
      "position_m": its position}``, so a recorder knows where episodes start.
    * A ``rotor_cmd`` stamped with the current state's time advances one control period and
      publishes the next state; a command with any other stamp is stale or early and ignored.
    """

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        self.cfg = declare_config(self, SimConfig)
        self.node_cfg = declare_config(self, SimulatorNodeConfig, read_only=True)
        self.complaints = Complaints(self)
        reject_unknown_parameters(self)
        self._pending_cfg: SimConfig | None = None
        runtime_parameters(self, [SimConfig], self._on_config_change)
        self.sim = QuadrotorSim(self.cfg)
        self._tick = 0
        self._episode_started = False
        self._command: np.ndarray | None = None
        self._wrench: dict[int, WrenchStamped] = {}
        self._wind: dict[int, Vector3Stamped] = {}

        self._odom_pub = self.create_publisher(Odometry, ODOM, LOOP_QOS)
        self._rotor_pub = self.create_publisher(JointState, ROTOR_SPEED, LOOP_QOS)
        self._clock_pub = (self.create_publisher(Clock, CLOCK, LOOP_QOS)
                           if self.node_cfg.publish_clock else None)
        self._episode_pub = self.create_publisher(String, EPISODE, LOOP_QOS)
        self._resets = 0
        self.create_subscription(JointState, ROTOR_CMD, self._on_command, LOOP_SUB_QOS, raw=True)
        if self.node_cfg.wait_for_disturbance:
            self.create_subscription(WrenchStamped, WRENCH,
                                     lambda m: self._on_disturbance(self._wrench, m), LOOP_SUB_QOS)
            self.create_subscription(Vector3Stamped, WIND,
                                     lambda m: self._on_disturbance(self._wind, m), LOOP_SUB_QOS)
        self.create_service(SetParameters, SIM_RESET, self._on_reset)
        self._odom = cdr.OdometryEncoder(self.node_cfg.world_frame,
                                         body_frame(self.get_namespace()))
        self._rotor = rotor_encoder()
        self._clock_msg = Clock()
        self.get_logger().info(
            f'simulator ready: {self.cfg.pyb_freq_hz} Hz physics, {self.cfg.ctrl_freq_hz} Hz '
            f'control, drag={self.cfg.drag}, ground_effect={self.cfg.ground_effect}, '
            f'motor_time_constant_s={self.cfg.motor_time_constant_s}, '
            f'wait_for_disturbance={self.node_cfg.wait_for_disturbance}, odom frames '
            f'{self.node_cfg.world_frame} -> {body_frame(self.get_namespace())}')

    def _on_config_change(self, changed: dict) -> None:
        """Accepted changes of the physics rebuild the simulator at the next reset."""
        self._pending_cfg = changed[SimConfig]

    def _rebuild(self, cfg: SimConfig) -> None:
        """A new simulator for changed parameters; sim time goes on from where it was (at a
        new physics rate, from the first tick of that rate not before it)."""
        old, now = dataclasses.asdict(self.cfg), self._now()
        self.sim.close()
        self.cfg, self._pending_cfg = cfg, None
        self.sim = QuadrotorSim(cfg)
        self._tick = self._first_tick_at(now)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{k}={v!r}' for k, v in dataclasses.asdict(cfg).items() if old[k] != v))

    def _first_tick_at(self, ns: int) -> int:
        return -(-ns * self.cfg.pyb_freq_hz // 1_000_000_000)

    def _now(self) -> int:
        """Sim time of the current state, ns."""
        return ticks_to_ns(self._tick, self.cfg.pyb_freq_hz)

    # -- episode protocol ------------------------------------------------------------

    def _on_reset(self, request, response):
        try:
            kwargs = parse_reset(request, EPISODE_FIELDS + CONTINUE_FIELDS, START_FIELDS)
        except ConfigError as exc:
            return answer_reset(self, response, exc)
        graph = {k: kwargs.pop(k) for k in CONTINUE_FIELDS if k in kwargs}
        if 'episode' in kwargs:
            kwargs['seed'] = episode_seed(kwargs.get('seed', 0), kwargs.pop('episode'))
        if self._pending_cfg is not None:
            self._rebuild(self._pending_cfg)
        try:
            state = self.sim.reset(**kwargs)
        except (ConfigError, ValueError, TypeError) as exc:
            return answer_reset(self, response, exc)
        if 'after_stamp_ns' in graph:  # the first tick at or after it, then one period on
            self._tick = max(self._tick, self._first_tick_at(graph['after_stamp_ns']))
        self._resets = graph.get('episode_number', self._resets)
        self._tick += self.cfg.substeps
        self._episode_started = True
        self._command = None
        now = self._now()
        self._prune(now)
        wait_for_known_subscribers(self, (self._odom_pub, self._rotor_pub, self._episode_pub),
                                   at_least={self._odom_pub: self.node_cfg.odom_subscribers})
        self._episode_pub.publish(String(data=json.dumps({
            'episode': self._resets, 'seed': kwargs.get('seed'), 'start_stamp_ns': now,
            'position_m': state.position_m.tolist()})))
        self._resets += 1
        self._publish(state)
        return answer_reset(self, response)

    # -- lockstep --------------------------------------------------------------------

    def _on_command(self, data: bytes) -> None:
        now = self._now()
        try:
            t, rad_s = decode_rotor_command(data)
        except ValueError as exc:
            self.complaints.error(f'rotor_cmd rejected: {exc}')
            return
        if not self._episode_started:
            self.complaints.warning('rotor_cmd before the first reset: ignored')
            return
        if t != now:
            kind = 'stale' if t < now else 'early'
            self.complaints.warning(f'{kind} rotor_cmd: header.stamp={t * 1e-9:.9f} s, but '
                                    f'the current state is at t={now * 1e-9:.9f} s: ignored')
            return
        try:
            command = self.sim.check_command(rad_s)
        except ValueError as exc:
            self.complaints.error(f'rotor_cmd for t={t * 1e-9:.6f} s rejected: {exc}')
            return
        # Only a valid command is kept: one waiting for its disturbance must not be replaced
        # by a rejected one, which would then be stepped.
        self._command = command
        self._try_step()

    def _on_disturbance(self, store: dict, msg) -> None:
        t = stamp_ns(msg.header.stamp)
        if isinstance(msg, WrenchStamped):
            f, tq = msg.wrench.force, msg.wrench.torque
            values = {'wrench.force': [f.x, f.y, f.z], 'wrench.torque': [tq.x, tq.y, tq.z]}
        else:
            values = {'vector': [msg.vector.x, msg.vector.y, msg.vector.z]}
        for name, xyz in values.items():
            if not all(math.isfinite(v) for v in xyz):
                topic = 'wrench' if isinstance(msg, WrenchStamped) else 'wind'
                self.complaints.error(f'disturbance/{topic} for t={t * 1e-9:.6f} s rejected: '
                                      f'{name}={xyz} is invalid: expected finite numbers')
                return
        if t >= self._now():
            store[t] = msg
            self._try_step()

    def _try_step(self) -> None:
        if self._command is None:
            return
        now = self._now()
        if self.node_cfg.wait_for_disturbance:
            wrench, wind = self._wrench.get(now), self._wind.get(now)
            if wrench is None or wind is None:
                return
            f, tq, w = wrench.wrench.force, wrench.wrench.torque, wind.vector
            try:
                self.sim.set_disturbance(force_n=[f.x, f.y, f.z], torque_nm=[tq.x, tq.y, tq.z],
                                         wind_mps=[w.x, w.y, w.z])
            except ValueError as exc:
                self.complaints.error(f'disturbance for t={now * 1e-9:.6f} s rejected: {exc}')
                return
        command, self._command = self._command, None
        state = self.sim.advance(command)
        self._tick += self.cfg.substeps
        self._prune(self._now())
        self._publish(state)

    def _prune(self, now: int) -> None:
        for store in (self._wrench, self._wind):
            for t in [t for t in store if t < now]:
                del store[t]

    def _publish(self, state) -> None:
        # The state first: the learner and the observers wait for it; rotor_speed and /clock
        # nobody in the loop waits for.
        now = self._now()
        self._odom_pub.publish(encode_state(self._odom, now, state))
        self._rotor_pub.publish(self._rotor.encode(now, (state.rotor_rpm * RPM_TO_RAD_S).tolist()))
        if self._clock_pub is not None:
            self._clock_msg.clock = ticks_to_stamp(self._tick, self.cfg.pyb_freq_hz)
            self._clock_pub.publish(self._clock_msg)

    def destroy_node(self):
        self.sim.close()
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(SimulatorNode, args))
