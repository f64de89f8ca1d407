"""The hover env over the ROS graph: ``step()`` publishes the rotor command for the current
state and returns when the next state and its reward have arrived, never an older one."""

from __future__ import annotations

import copy
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.task import Future
from stable_baselines3.common.vec_env import DummyVecEnv
from std_msgs.msg import String

from quad_rl.bags.topics import FLEET_TOPICS, episode_end_record
from quad_rl.sim.hover_env import HoverTask, HoverTaskConfig, ReplayableEpisodes
from quad_rl.sim.physics import SimConfig
from quad_rl.processes import NODE_LOSS_POLICIES, NodeLost
from quad_rl.control.reward import ATTENTION_MODES, NUM_EVALUATORS, RewardConfig
from quad_rl.ros.peers import PeerWaits, Peers, StartMissed, node_set_parameters
from quad_rl.ros.protocol import (DISTURBANCE_RESET, EPISODE, LOOP_QOS, REWARD_RESET,
                                  LockstepClient, env_namespace, fleet_namespace, state_of)
from quad_rl.ros.runtime import wait_for_known_subscribers
from quad_rl.learning.train_config import TrainConfig


class LockstepHoverEnv(ReplayableEpisodes, PeerWaits, gym.Env):
    """The hover task of :class:`quad_rl.sim.hover_env.HoverEnv`, with the simulator and the
    reward node on the other side of real topics: in this process on one executor
    (``composed``), as the installed executables (``processes``), or already running
    (``external``, e.g. from a launch file), plus the disturbance node when ``disturbance``
    holds its parameters. For the same seed and actions it returns what HoverEnv returns,
    step for step.

    Node faults: a step (or reset answer) that has not come within ``step_timeout_s`` means a
    peer went quiet when its process (one this env started) has exited, or when it does not
    answer a parameter-service probe sent a third of the way in. The env logs one line naming
    the node and, per ``on_node_loss``: ``stop`` raises :class:`quad_rl.processes.NodeLost`;
    ``wait`` ends the episode (truncated, ``info['cut_short']`` = the node) and the next
    ``reset()`` waits up to ``node_wait_s`` for the node to answer again (restarted by
    someone, with the same namespace and parameters), then starts a fresh episode, or raises
    NodeLost; ``restart`` does the same after restarting the processes it started itself.
    Either way the episode is marked 'cut short' in the bag (an end record on ``episode``).
    With every peer answering, a step that still does not complete is a TimeoutError after
    ``max(5 s, 3 step_timeout_s)``."""

    metadata = {'render_modes': []}

    def __init__(self, task: HoverTaskConfig | None = None, sim: SimConfig | None = None,
                 reward: RewardConfig | None = None, mode: str = 'composed',
                 namespace: str = '', context=None, peer_timeout_s: float = 10.0,
                 step_timeout_s: float = 1.5, log_dir=None, disturbance: dict | None = None,
                 on_node_loss: str = 'stop', node_wait_s: float = 30.0,
                 publish_clock: bool = True):
        super().__init__()
        if on_node_loss not in NODE_LOSS_POLICIES:
            raise ValueError(f'on_node_loss={on_node_loss!r} is invalid: expected one of '
                             f'{NODE_LOSS_POLICIES}')
        if not step_timeout_s > 0 or not node_wait_s >= 0:
            raise ValueError(f'step_timeout_s={step_timeout_s!r}, node_wait_s={node_wait_s!r} '
                             'are invalid: expected a value > 0 and a value >= 0')
        self.on_node_loss = on_node_loss
        self.node_wait_s = node_wait_s
        self.answer_timeout_s = max(5.0, 3 * step_timeout_s)
        self.sim_cfg = sim or SimConfig()
        self.task = HoverTask(task or HoverTaskConfig(), self.sim_cfg)
        self.observation_space = self.task.observation_space
        self.action_space = self.task.action_space
        self.step_timeout_s = step_timeout_s
        self.node = None
        self._own_context = context is None
        if context is None:
            context = rclpy.Context()
            rclpy.init(context=context)
        self.context = context
        ns = {'namespace': namespace} if namespace else {}
        self.node = Node('learner', context=context, **ns)
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        params = node_set_parameters(self.task.cfg, self.sim_cfg, reward, disturbance,
                                     publish_clock)
        self.reward_mode = params['reward']['mode']
        self.peers = Peers(self.node, params, mode, self.executor, log_dir)
        self._continue_graph = False
        self._episode_start_ns: int | None = None
        self._last_obs = self._last_info = None
        self._end_records = False

        self._state: tuple | None = None  # (stamp ns, pose, twist) of the newest state
        self._rewards: dict[int, dict] = {}  # reward values by the stamp of their state
        self._stamp = -1  # the stamp of the state the next command answers
        self._last_ns = 0  # every state is after it: a reset takes one control period
        self._waiting: Future | None = None
        self._episode_pub = self.node.create_publisher(String, EPISODE, LOOP_QOS)
        self.client = LockstepClient(
            self.node, self._on_odom, self._on_reward,
            peer_resets=[REWARD_RESET] + ([DISTURBANCE_RESET] if disturbance else []),
            answer_s=self.answer_timeout_s)
        self._episode = -1
        self._steps = 0
        self._wait_for_peers(peer_timeout_s)

    @property
    def peer_processes(self) -> dict:
        """The live peer processes this env started (graph processes), by node name."""
        return self.peers.processes

    @property
    def peer_commands(self) -> dict:
        """The command lines that started them (a restart uses the same), by node name."""
        return self.peers.commands

    # -- plumbing ------------------------------------------------------------------

    def _wait_for_peers(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            missing = self.client.missing()
            if not missing:
                return
            if time.monotonic() > deadline:
                self.close()
                raise TimeoutError(f'peers not matched after {timeout_s} s: missing '
                                   f'{", ".join(missing)}')
            self._spin(Future(), 0.02)

    def _on_odom(self, t: int, pose, twist) -> None:
        # The first state newer than the last one is the simulator's answer: another that
        # comes after it (a rogue publisher's) never replaces it.
        if t > self._last_ns and (self._state is None or self._state[0] <= self._last_ns):
            self._state = (t, pose, twist)
            self._check_complete()

    def _on_reward(self, t: int, values: dict) -> None:
        self._rewards.setdefault(t, values)
        self._check_complete()

    def _check_complete(self) -> None:
        if (self._waiting is not None and not self._waiting.done()
                and self._state is not None and self._state[0] in self._rewards):
            self._waiting.set_result(True)

    # -- node faults -----------------------------------------------------------------

    def _awaited(self) -> str:
        """What the step waits for that has not come: the state, or its reward."""
        if self._state is None or self._state[0] <= self._last_ns:
            after = f' after t={self._last_ns * 1e-9:.3f} s' if self._last_ns >= 0 else ''
            return f'the state{after} (odom)'
        return f'the reward for the state at t={self._state[0] * 1e-9:.3f} s'

    def _end_episode(self, outcome: str, reason: str) -> None:
        """Publish the end record of the running episode, so the bag shows its outcome."""
        if self._episode_start_ns is None:
            return
        self._episode_pub.publish(String(data=episode_end_record(
            self._episode_start_ns, max(self._last_ns, self._episode_start_ns), outcome, reason,
            self._episode)))
        self._episode_start_ns = None
        self._end_records = True

    def _await_state(self, resend=None):
        """Wait (``self._waiting`` must be set) for the first state newer than the last one
        and its reward; returns the state and the reward values."""
        self._check_complete()
        self._wait(self._waiting, self._awaited, resend)
        t, pose, twist = self._state
        self._last_ns = self._stamp = t
        reward = self._rewards.pop(t)
        for old in [k for k in self._rewards if k < t]:
            del self._rewards[old]
        return state_of(pose, twist), reward

    # -- gymnasium -----------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        start, sim_seed = self._begin_episode()
        for attempt in range(3):
            if self.peers.lost:  # on_node_loss wait or restart: the lost node must answer
                back = self.peers.await_return(self.on_node_loss, self.node_wait_s,
                                               lambda t: self._spin(Future(), t),
                                               self.context.ok)
                # A restarted simulator's sim time and episode numbers start over.
                self._continue_graph = 'simulator' in back
            try:
                self.peers.check_processes('the reset')
                state = self._reset_graph(start, sim_seed)
                break
            except (NodeLost, StartMissed) as exc:
                if self._state is not None and self._episode_start_ns is None:
                    # The episode's first state came, its reward did not.
                    self._episode_start_ns = self._state[0]
                self._end_episode('cut short', str(exc))
                if isinstance(exc, StartMissed) and attempt < 2:
                    self.node.get_logger().warning(f'{exc}: resetting again to the same start')
                    self._continue_graph = True  # past the stamps the missed start used
                    continue
                if self.on_node_loss == 'stop' or attempt == 2:
                    self.node.get_logger().error(f'{exc}: stopping')
                    raise
                self.node.get_logger().error(
                    f'{exc}: waiting up to {self.node_wait_s:g} s for it to answer again '
                    f'(on_node_loss={self.on_node_loss})')
        self.task.reset()
        self._steps = 0
        self._last_obs = self.task.observe(state)
        self._last_info = self.task.info(state)
        return self._last_obs, self._last_info

    def _reset_graph(self, start, sim_seed: int):
        """The reset protocol: reward and disturbance nodes, then the simulator, whose first
        state (and its reward) starts the episode."""
        wait_for_known_subscribers(self.node, (self.client.cmd_pub,))
        # The newest sim time seen: a restarted simulator continues past it.
        seen = max([self._last_ns, 0] + ([self._state[0]] if self._state is not None else []))
        self._state = None
        self._rewards.clear()
        self._episode_start_ns = None
        sim = {'seed': sim_seed, 'position_m': start.tolist()}
        if self._continue_graph:
            sim.update(after_stamp_ns=seen, episode_number=self._episode)
        calls = 1 + len(self.client.peer_resets)
        done = self.client.reset({'seed': sim_seed, 'episode': self._episode}, sim)
        try:
            # A reset callback may wait up to 2 s for its publishers to be matched
            # (wait_for_known_subscribers), deaf to probes meanwhile; each call may be made
            # three times (LockstepClient).
            self._wait(done, 'the answers of the reset services', busy_s=2.0,
                       timeout_s=calls * 3 * self.answer_timeout_s + 1.0)
        finally:
            if not done.done():
                self.client.cancel()
        done.result()
        self._waiting = Future()
        try:
            state, _ = self._await_state()
        except TimeoutError as exc:
            raise StartMissed(str(exc)) from None
        self._continue_graph = False
        self._episode_start_ns = self._last_ns
        return state

    def step(self, action):
        self.send_action(action)
        return self.receive_step()

    def send_action(self, action) -> None:
        """The first half of :meth:`step`: publish the rotor command for the current state.
        A vectorized env sends every env's action before it waits for any, so their
        simulators step at the same time."""
        if not np.all(np.isfinite(action)):
            raise ValueError(f'action={np.asarray(action).tolist()} is invalid: expected '
                             'finite numbers in [-1, 1]')
        if self.peers.lost:
            raise RuntimeError('the episode was cut short (a node went quiet): call reset()')
        self._record_action(action)
        self._action = action
        self._waiting = Future()
        self._command = self.client.command(self.task.rotor_speeds_rad_s(action), self._stamp)

    def receive_step(self):
        """The second half of :meth:`step`: wait for the next state and its reward, and
        return what step() returns."""
        command = self._command
        try:
            state, reward = self._await_state(resend=lambda: self.client.cmd_pub.publish(command))
        except NodeLost as exc:
            return self._cut_short(exc)
        self._steps += 1
        terminated = self.task.terminated(state)
        truncated = not terminated and self._steps >= self.task.max_steps
        info = self.task.info(state)
        info['env_reward'] = reward['env_reward']
        if self.reward_mode in ATTENTION_MODES:
            info['reward_weights'] = np.array([reward[f'weight_{i}']
                                               for i in range(NUM_EVALUATORS)])
            info['reward_q'] = np.array([reward[f'q_{i}'] for i in range(NUM_EVALUATORS)])
        obs = self.task.observe(state, self._action)
        self._last_obs, self._last_info = obs, info
        return obs, self.task.reward(reward['reward'], terminated), terminated, truncated, info

    def _cut_short(self, exc: NodeLost):
        """A node went quiet mid-episode: mark the episode cut short, then stop (raise) or
        end it (truncated, ``info['cut_short']``) so the next reset() waits for the node."""
        self._end_episode('cut short', str(exc))
        if self.on_node_loss == 'stop':
            self.node.get_logger().error(f'{exc}: stopping (on_node_loss=stop)')
            raise exc
        self.node.get_logger().error(
            f'{exc}: episode cut short; the next reset waits up to {self.node_wait_s:g} s for '
            f'it to answer again (on_node_loss={self.on_node_loss})')
        info = dict(self._last_info, env_reward=0.0, cut_short=', '.join(exc.nodes))
        return self._last_obs, 0.0, False, True, info

    def close(self):
        if self.node is not None and self._end_records and self.context.ok():
            # An end record must reach the recorder before this node goes (Fast DDS acks on
            # its heartbeat period, so this may take the whole second).
            self._episode_pub.wait_for_all_acked(Duration(seconds=1.0))
            self._end_records = False
        if self.node is not None:
            self.peers.close()
            self.executor.shutdown()
            self.node.destroy_node()
            self.node = None
            if self._own_context:
                rclpy.try_shutdown(context=self.context)


class LockstepVecEnv(DummyVecEnv):
    """N lockstep envs stepped together: every env's command is published before any env's
    answer is awaited, so their simulators (and reward nodes) step at the same time, as N
    processes each over graph processes. Otherwise exactly DummyVecEnv: the same seeds (env
    i with seed + i), auto-reset with ``terminal_observation`` in the info and the reset state
    as the returned observation, so each env's trajectory is the one it has alone."""

    def step_wait(self):
        for env, action in zip(self.envs, self.actions):
            env.send_action(action)
        for i, env in enumerate(self.envs):
            obs, self.buf_rews[i], terminated, truncated, self.buf_infos[i] = env.receive_step()
            self.buf_dones[i] = terminated or truncated
            self.buf_infos[i]['TimeLimit.truncated'] = truncated and not terminated
            if self.buf_dones[i]:
                self.buf_infos[i]['terminal_observation'] = obs
                obs, self.reset_infos[i] = env.reset()
            self._save_obs(i, obs)
        return (self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones),
                copy.deepcopy(self.buf_infos))


def env_namespaces(cfg: TrainConfig) -> list[str]:
    """The namespaces of a graph run's node sets: ``cfg.namespaces``, or env_namespace(i)."""
    return cfg.namespaces or [env_namespace(i) for i in range(cfg.n_envs)]


def recorded_topics(cfg: TrainConfig) -> tuple[list[str], list[str] | None]:
    """(namespaces, topics) a graph run records: every env's loop topics, or with fleets
    every fleet's (None: the recorder's default, the loop topics)."""
    if cfg.fleet_size:
        return ([fleet_namespace(j) for j in range(cfg.n_envs // cfg.fleet_size)],
                list(FLEET_TOPICS))
    return env_namespaces(cfg), None


def graph_vec_env(cfg: TrainConfig, log_dir: Path | None = None):
    """The training envs of a graph run (quad_rl.learning.training.VecEnvFactory): with
    ``cfg.fleet_size`` the fleets' VecEnv (quad_rl.ros.fleet_env), else ``cfg.n_envs``
    LockstepHoverEnvs, the i-th driving the simulator/reward(/disturbance) nodes of the i-th
    of env_namespaces(cfg), started per ``cfg.graph``; the first env's simulator is the
    graph's one /clock (docs/design.md §3)."""
    if cfg.fleet_size:
        from quad_rl.ros.fleet_env import fleet_vec_env
        return fleet_vec_env(cfg, log_dir)
    task, sim, reward = cfg.configs()

    def make(namespace: str, publish_clock: bool):
        # Each env's node processes log to a folder of their own: <log_dir>/quad_<i>/.
        return lambda: LockstepHoverEnv(
            task, sim, reward, mode=cfg.graph, namespace=namespace,
            log_dir=None if log_dir is None else log_dir / namespace.strip('/'),
            disturbance=cfg.disturbance or None,
            on_node_loss=cfg.on_node_loss, node_wait_s=cfg.node_wait_s,
            step_timeout_s=cfg.step_timeout_s, peer_timeout_s=cfg.peer_timeout_s,
            publish_clock=publish_clock)
    namespaces = env_namespaces(cfg)
    return LockstepVecEnv([make(ns, ns == namespaces[0]) for ns in namespaces])
