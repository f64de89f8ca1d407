"""disturbance node: answers every new state on ``odom`` with the external force and the wind
of the models in quad_rl.disturbances, stamped for that state's step."""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Mapping

from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node

from quad_rl.config import ConfigError, doc_of, episode_seed, from_mapping
from quad_rl.disturbances.params import (NODE_NAME, DisturbanceConfig, default_ros_parameters,
                                         flatten_parameters, parse_ros_parameters)
from quad_rl.disturbances import MODELS, ComposedDisturbance, DisturbanceInput, build_disturbance
from quad_rl.sim.physics import SimConfig
from quad_rl.cdr import header_frame_id
from quad_rl.ros.protocol import (DISTURBANCE_RESET, EPISODE_FIELDS, LOOP_QOS, LOOP_SUB_QOS, ODOM,
                                  WIND, WRENCH, answer_reset, ns_to_stamp, parameter_value,
                                  parse_reset, screen_state, state_of)
from quad_rl.ros.runtime import Complaints, run_node, wait_for_known_subscribers, wall_timer

# The control period the models step by comes from the simulator's rates, declared under the
# simulator's names so one parameter file can serve both nodes.
RATE_PARAMS = ('pyb_freq_hz', 'ctrl_freq_hz')


def _description(name: str) -> str:
    section, _, key = name.rpartition('.')
    if section in MODELS:
        return doc_of(MODELS[section].config_class, key)
    cls = SimConfig if name in RATE_PARAMS else DisturbanceConfig
    return doc_of(cls, name)


def build_from_parameters(values: Mapping[str, Any]
                          ) -> tuple[DisturbanceConfig, ComposedDisturbance, float]:
    """(node config, composed models, control period s) from the node's parameter values
    (dotted names); raises a one-line ConfigError naming the bad parameter."""
    rates = from_mapping(SimConfig, {k: values[k] for k in RATE_PARAMS if k in values})
    config, spec = parse_ros_parameters({k: v for k, v in values.items()
                                         if k not in RATE_PARAMS})
    return config, build_disturbance(spec, rates.ctrl_dt_s), rates.ctrl_dt_s


class DisturbanceNode(Node):
    """Lockstep peer of the simulator (run it with ``wait_for_disturbance:=true``):

    * every ``odom`` newer than the last is answered with exactly one ``disturbance/wrench``
      (force N, torque N m, world frame) and one ``disturbance/wind`` (m/s, world frame), both
      stamped with that odom's stamp and in its frame (the simulator's ``world_frame``); the
      models get the episode time (s since the episode's first odom, on the control grid
      k dt) and the world-frame position and velocity.
    * ``disturbance/reset`` (rcl_interfaces/srv/SetParameters, optional ints ``seed``, default
      the ``seed`` parameter, and ``episode``, default 0) reseeds the models with
      ``episode_seed(seed, episode)`` and makes the next odom the episode start. Before the
      first reset the node behaves as after ``reset(seed=<seed parameter>, episode=0)``.
    * Accepted parameter changes rebuild the models at the next reset.
    """

    def __init__(self, **kwargs):
        # Sections such as `sine_z: {model: sine}` are named by the user, so whatever the
        # parameter file holds is declared; the defaults of every model are declared too.
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True,
                         **kwargs)
        self.complaints = Complaints(self)
        defaults = flatten_parameters(default_ros_parameters())
        defaults.update({k: getattr(SimConfig(), k) for k in RATE_PARAMS})
        for name, value in defaults.items():
            if not self.has_parameter(name):
                self.declare_parameter(name, value, ParameterDescriptor(
                    description=_description(name), dynamic_typing=True))
        self.config, self.disturbance, self.dt_s = build_from_parameters(
            self._parameter_values())
        self._pending: tuple[DisturbanceConfig, ComposedDisturbance, float] | None = None
        self.disturbance.reset(episode_seed(self.config.seed, 0))
        self._episode_start_ns: int | None = None
        self._last_ns = 0  # every state is after it: a reset takes one control period
        self._warned_dt = False
        self._wire()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        # The reset service appears only once the simulator is connected both ways: the
        # simulator publishes an episode's first state once, and waits for our answer to it.
        self._match_timer = wall_timer(self, 0.02, self._offer_reset)
        self.get_logger().info(f'{self.get_name()} ready: {self._describe()}')

    def _wire(self) -> None:
        """The node's topics (the fleet node has its own)."""
        self._wrench = WrenchStamped()
        self._wind = Vector3Stamped()
        self._wrench_pub = self.create_publisher(WrenchStamped, WRENCH, LOOP_QOS)
        self._wind_pub = self.create_publisher(Vector3Stamped, WIND, LOOP_QOS)
        self._odom_sub = self.create_subscription(Odometry, ODOM, self._on_odom, LOOP_SUB_QOS,
                                                  raw=True)

    def _offer_reset(self) -> None:
        if (self._odom_sub.get_publisher_count() > 0
                and self._wrench_pub.get_subscription_count() > 0
                and self._wind_pub.get_subscription_count() > 0):
            self._match_timer.cancel()
            self.create_service(SetParameters, DISTURBANCE_RESET, self._on_reset)

    def _parameter_values(self) -> dict[str, Any]:
        return {name: parameter_value(p.to_parameter_msg())
                for name, p in self.get_parameters_by_prefix('').items()}

    def _describe(self) -> str:
        """The models and their parameters, for the log."""
        parts = []
        for name, model in zip(self.disturbance.names, self.disturbance.models):
            params = ', '.join(f'{k}={v!r}' for k, v in dataclasses.asdict(model.config).items())
            label = name if name == model.model_name else f'{name} = {model.model_name}'
            parts.append(f'{label} ({model.channel}: {params})')
        return (f'seed {self.config.seed}, dt {self.dt_s:.6g} s, '
                + ('; '.join(parts) or 'no models (zero force and wind)'))

    def _on_set_parameters(self, params) -> SetParametersResult:
        values = self._parameter_values()
        values.update({p.name: parameter_value(p.to_parameter_msg()) for p in params})
        try:
            build_from_parameters(values)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params) -> None:
        # Once rclpy has stored an accepted change: the models to rebuild at the next reset.
        self._pending = build_from_parameters(self._parameter_values())

    def _on_reset(self, request, response):
        try:
            values = parse_reset(request, EPISODE_FIELDS)
        except ConfigError as exc:
            return answer_reset(self, response, exc)
        config = self._pending[0] if self._pending else self.config
        seed = episode_seed(values.get('seed', config.seed), values.get('episode', 0))
        if self._pending is not None:
            (self.config, self.disturbance, self.dt_s), self._pending = self._pending, None
            self.get_logger().info(f'parameters changed: {self._describe()}')
        self.disturbance.reset(seed)
        self._episode_start_ns = None
        wait_for_known_subscribers(self, (self._wrench_pub, self._wind_pub))
        return answer_reset(self, response)

    def _on_odom(self, data: bytes) -> None:
        # Stepping the models on an old state would shift the whole series; a broken one
        # never reaches them.
        t_ns, pose, twist, usable = screen_state(self.complaints, data, self._last_ns,
                                                 'no disturbance')
        if not usable:
            return
        self._check_period(t_ns)
        self._last_ns = t_ns
        if self._episode_start_ns is None:
            self._episode_start_ns = t_ns
        # Episode time on the control grid: stamps are whole nanoseconds, so their differences
        # jitter by 1 ns with the episode's start; k dt makes the series a function of (seed,
        # episode, step) alone, the same as quad-rl disturbances samples.
        step = round((t_ns - self._episode_start_ns) * 1e-9 / self.dt_s)
        state = state_of(pose, twist)
        force_n, wind_mps = self.disturbance.step(
            step * self.dt_s, DisturbanceInput(state.position_m, state.velocity_mps))
        stamp = ns_to_stamp(t_ns)
        # In the frame of the state they answer: the simulator's world_frame.
        self._wrench.header.frame_id = self._wind.header.frame_id = header_frame_id(data)
        self._wrench.header.stamp = stamp
        f = self._wrench.wrench.force
        f.x, f.y, f.z = force_n.tolist()
        self._wind.header.stamp = stamp
        w = self._wind.vector
        w.x, w.y, w.z = wind_mps.tolist()
        self._wrench_pub.publish(self._wrench)
        self._wind_pub.publish(self._wind)

    def _check_period(self, t_ns: int) -> None:
        """Stateful models advance one dt per odom: say so once if the stamps disagree."""
        if self._last_ns < 0 or self._warned_dt:
            return
        gap_s = (t_ns - self._last_ns) * 1e-9
        if abs(gap_s - self.dt_s) > 0.01 * self.dt_s:
            self._warned_dt = True
            self.get_logger().warning(
                f'odom stamps {gap_s:.6g} s apart, but the models step {self.dt_s:.6g} s per '
                "odom: set ctrl_freq_hz to the simulator's (or a state was missed)")


def main(args=None):
    sys.exit(run_node(DisturbanceNode, args))
