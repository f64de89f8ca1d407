"""The hover env over the ROS graph: ``step()`` publishes the rotor command for the current
state and returns when the next state and its reward have arrived, never an older one."""

from __future__ import annotations

import contextlib
import dataclasses
import time

import gymnasium as gym
import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import JointState

from quad_rl.graph import node_executable, node_processes, params_args, ros_environment
from quad_rl.hover_env import HoverTask, HoverTaskConfig
from quad_rl.nodes.disturbance import DisturbanceNode, flatten_parameters
from quad_rl.nodes.conversions import odometry_to_state, parameter, rotor_message, stamp_ns
from quad_rl.nodes.qos import LOOP_QOS
from quad_rl.nodes.reward import RewardNode, reward_values
from quad_rl.nodes.runtime import wait_for_known_subscribers
from quad_rl.nodes.simulator import SimulatorNode
from quad_rl.physics import SimConfig
from quad_rl.reward import RewardConfig

GRAPH_MODES = ('composed', 'processes', 'external')
PEER_NODES = {'simulator': SimulatorNode, 'reward': RewardNode, 'disturbance': DisturbanceNode}


class LockstepHoverEnv(gym.Env):
    """The hover task of :class:`quad_rl.hover_env.HoverEnv`, with the simulator and the
    reward node on the other side of real topics: in this process on one executor
    (``composed``), as the installed executables (``processes``), or already running
    (``external``, e.g. from a launch file), plus the disturbance node when ``disturbance``
    holds its parameters. For the same seed and actions it returns what HoverEnv returns,
    step for step."""

    metadata = {'render_modes': []}

    def __init__(self, task: HoverTaskConfig | None = None, sim: SimConfig | None = None,
                 reward: RewardConfig | None = None, mode: str = 'composed',
                 namespace: str = '', context=None, peer_timeout_s: float = 10.0,
                 step_timeout_s: float = 5.0, log_dir=None, disturbance: dict | None = None):
        super().__init__()
        if mode not in GRAPH_MODES:
            raise ValueError(f'mode={mode!r} is invalid: expected one of {GRAPH_MODES}')
        self.sim_cfg = sim or SimConfig()
        self.task = HoverTask(task or HoverTaskConfig(), self.sim_cfg)
        self.reward_cfg = dataclasses.replace(
            reward or RewardConfig(mode='env'),
            target_position_m=list(self.task.cfg.target_position_m),
            dt_s=self.sim_cfg.ctrl_dt_s)
        self.observation_space = self.task.observation_space
        self.action_space = self.task.action_space
        self.step_timeout_s = step_timeout_s
        self._stack = contextlib.ExitStack()
        self._own_context = context is None
        if context is None:
            context = rclpy.Context()
            rclpy.init(context=context)
        self.context = context
        ns = {'namespace': namespace} if namespace else {}
        self.node = Node('learner', context=context, **ns)
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self._peers = []
        sim_params = {f.name: getattr(self.sim_cfg, f.name)
                      for f in dataclasses.fields(SimConfig)}
        sim_params['wait_for_disturbance'] = bool(disturbance)
        peers = [('simulator', sim_params), ('reward', dataclasses.asdict(self.reward_cfg))]
        if disturbance:
            peers.append(('disturbance', dict(flatten_parameters(disturbance),
                                              ctrl_freq_hz=self.sim_cfg.ctrl_freq_hz,
                                              pyb_freq_hz=self.sim_cfg.pyb_freq_hz)))
        if mode == 'composed':
            for name, params in peers:
                peer = PEER_NODES[name](context=context, parameter_overrides=[
                    Parameter(k, value=v) for k, v in params.items()], **ns)
                self._peers.append(peer)
                self.executor.add_node(peer)
        elif mode == 'processes':
            commands = [[str(node_executable(name))] + params_args(overrides=params,
                                                                   namespace=namespace)
                        for name, params in peers]
            env = ros_environment(int(context.get_domain_id()))
            self._stack.enter_context(node_processes(commands, env, log_dir))

        self._state_msg: Odometry | None = None
        self._reward_msgs: dict[int, JointState] = {}
        self._last_ns = -1
        self._waiting: Future | None = None
        self._cmd = rotor_message(np.zeros(4), Odometry().header.stamp)
        self._cmd_pub = self.node.create_publisher(JointState, 'rotor_cmd', LOOP_QOS)
        self._odom_sub = self.node.create_subscription(Odometry, 'odom', self._on_odom,
                                                       LOOP_QOS)
        self._reward_sub = self.node.create_subscription(JointState, 'reward', self._on_reward,
                                                         LOOP_QOS)
        self._sim_reset = self.node.create_client(SetParameters, 'reset')
        self._reward_reset = self.node.create_client(SetParameters, 'reward/reset')
        self._disturbance_reset = (self.node.create_client(SetParameters, 'disturbance/reset')
                                   if disturbance else None)
        self._episode = -1
        self._steps = 0
        self._wait_for_peers(peer_timeout_s)

    # -- plumbing ------------------------------------------------------------------

    def _wait_for_peers(self, timeout_s: float) -> None:
        checks = (('simulator odom publisher', lambda: self._odom_sub.get_publisher_count()),
                  ('simulator rotor_cmd subscriber',
                   lambda: self._cmd_pub.get_subscription_count()),
                  ('simulator reset service', self._sim_reset.service_is_ready),
                  ('reward node reward publisher',
                   lambda: self._reward_sub.get_publisher_count()),
                  ('reward node reward/reset service', self._reward_reset.service_is_ready))
        if self._disturbance_reset is not None:
            checks += (('disturbance node disturbance/reset service',
                        self._disturbance_reset.service_is_ready),)
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [name for name, ok in checks if not ok()]
            if not missing:
                return
            if time.monotonic() > deadline:
                self.close()
                raise TimeoutError(f'peers not matched after {timeout_s} s: missing '
                                   f'{", ".join(missing)}')
            self._spin(Future(), 0.02)

    def _spin(self, future: Future, timeout_s: float = 0.1) -> None:
        try:
            self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        except Exception:
            # A signal shuts the context down under the executor, which may then fail in
            # the middle of a callback: that is an interrupt, not an error of the graph.
            if not self.context.ok():
                raise KeyboardInterrupt from None
            raise

    def _on_odom(self, msg: Odometry) -> None:
        if stamp_ns(msg.header.stamp) > self._last_ns:
            self._state_msg = msg
            self._check_complete()

    def _on_reward(self, msg: JointState) -> None:
        self._reward_msgs[stamp_ns(msg.header.stamp)] = msg
        self._check_complete()

    def _check_complete(self) -> None:
        if (self._waiting is not None and not self._waiting.done()
                and self._state_msg is not None
                and stamp_ns(self._state_msg.header.stamp) in self._reward_msgs):
            self._waiting.set_result(True)

    def _wait(self, future: Future, what: str, resend=None) -> None:
        """Spin until ``future`` is done; every second without it, call ``resend`` (the
        simulator steps once per stamp, so a repeated command is harmless)."""
        start = time.monotonic()
        next_resend = start + 1.0
        while not future.done():
            if not self.context.ok():
                raise KeyboardInterrupt
            now = time.monotonic()
            if now > start + self.step_timeout_s:
                raise TimeoutError(f'{what} did not arrive within {self.step_timeout_s} s: '
                                   'a node of the graph went quiet')
            if resend is not None and now > next_resend:
                resend()
                next_resend = now + 1.0
            self._spin(future)

    def _next_state(self, resend=None):
        """Wait for the first state newer than the last one and its reward."""
        self._waiting = Future()
        self._check_complete()
        self._wait(self._waiting, 'the next state and its reward', resend)
        msg = self._state_msg
        t = stamp_ns(msg.header.stamp)
        self._last_ns = t
        reward = reward_values(self._reward_msgs.pop(t))
        for old in [k for k in self._reward_msgs if k < t]:
            del self._reward_msgs[old]
        return msg, odometry_to_state(msg), reward

    def _call_reset(self, client, params: list, attempts: int = 3) -> None:
        """Call a reset service, asking again when no answer comes: Fast DDS can drop the
        answer to a client whose response reader it has not matched yet."""
        for attempt in range(1, attempts + 1):
            future = client.call_async(SetParameters.Request(parameters=params))
            try:
                self._wait(future, f'the answer of {client.srv_name}')
                break
            except TimeoutError:
                client.remove_pending_request(future)
                if attempt == attempts:
                    raise
        result = future.result().results[0]
        if not result.successful:
            raise RuntimeError(f'{client.srv_name} refused the reset: {result.reason}')

    # -- gymnasium -----------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # Draws in the same order as HoverEnv, so one seed gives one start in both.
        start = self.task.start_position(self.np_random)
        sim_seed = int(self.np_random.integers(2**31))
        self._episode += 1
        wait_for_known_subscribers(self.node, (self._cmd_pub,))
        episode = [parameter('seed', sim_seed), parameter('episode', self._episode)]
        self._call_reset(self._reward_reset, episode)
        if self._disturbance_reset is not None:
            self._call_reset(self._disturbance_reset, episode)
        self._state_msg = None
        self._call_reset(self._sim_reset, [parameter('seed', sim_seed),
                                           parameter('position_m', start.tolist())])
        self._msg, state, _ = self._next_state()
        self.task.reset()
        self._steps = 0
        return self.task.observe(state), self.task.info(state)

    def step(self, action):
        if not np.all(np.isfinite(action)):
            raise ValueError(f'action={np.asarray(action).tolist()} is invalid: expected '
                             'finite numbers in [-1, 1]')
        cmd = rotor_message(self.task.rotor_speeds_rad_s(action), self._msg.header.stamp,
                            self._cmd)
        self._cmd_pub.publish(cmd)
        self._msg, state, reward = self._next_state(resend=lambda: self._cmd_pub.publish(cmd))
        self._steps += 1
        terminated = self.task.terminated(state)
        truncated = not terminated and self._steps >= self.task.max_steps
        info = self.task.info(state)
        info['env_reward'] = reward['env_reward']
        return (self.task.observe(state, action), float(reward['reward']), terminated,
                truncated, info)

    def close(self):
        for peer in self._peers:
            peer.destroy_node()
        self._peers = []
        self._stack.close()
        if self.node is not None:
            self.executor.shutdown()
            self.node.destroy_node()
            self.node = None
            if self._own_context:
                rclpy.try_shutdown(context=self.context)
