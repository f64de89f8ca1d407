"""Training over fleets: a stable-baselines3 VecEnv of F fleets of K vehicles, each fleet one
node set (``quad_rl.ros.nodes.fleet``) that steps its K vehicles on one message per hop.
Vehicle i of fleet j is env ``j K + i``; for the same seeds and actions the VecEnv returns
what a DummyVecEnv of F K in-process HoverEnvs returns, step for step."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import rclpy
from gymnasium.utils import seeding
from rclpy.duration import Duration
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState, MultiDOFJointState
from stable_baselines3.common.vec_env import VecEnv
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import String

from quad_rl.sim.hover_env import HoverTask, HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.processes import NODE_LOSS_POLICIES, NodeLost
from quad_rl.control.reward import ATTENTION_MODES, NUM_EVALUATORS, RewardConfig
from quad_rl.ros.nodes.fleet import FleetDisturbanceNode, FleetRewardNode, FleetSimulatorNode
from quad_rl.ros.peers import PeerWaits, Peers, StartMissed, node_set_parameters
from quad_rl.ros.protocol import (FLEET_COMMAND, FLEET_DISTURBANCE_RESET, FLEET_EPISODE,
                                  FLEET_RESET, FLEET_REWARD, FLEET_REWARD_RESET, FLEET_STATE,
                                  LOOP_QOS,
                                  LOOP_SUB_QOS, REWARD_NAMES, FleetLayout, call_in_order,
                                  fleet_namespace, fleet_reset_request, state_of)
from quad_rl.ros.runtime import Complaints, wait_for_known_subscribers
from quad_rl.learning.train_config import TrainConfig

FLEET_NODES = {'simulator': FleetSimulatorNode, 'reward': FleetRewardNode,
               'disturbance': FleetDisturbanceNode}
FLEET_EXECUTABLES = {name: f'fleet_{name}' for name in FLEET_NODES}
_REWARD, _ENV_REWARD = REWARD_NAMES.index('reward'), REWARD_NAMES.index('env_reward')
_Q = slice(2, 2 + NUM_EVALUATORS)
_WEIGHTS = slice(2 + NUM_EVALUATORS, 2 + 2 * NUM_EVALUATORS)


def fleet_node_set_parameters(task: HoverTaskConfig, sim: SimConfig,
                              reward: RewardConfig | None, disturbance: dict | None,
                              first: int, count: int, publish_clock: bool) -> dict[str, dict]:
    """The parameters of one fleet's node set, by node name: the per-vehicle node set's
    physics, reward and disturbance, and the fleet's vehicles."""
    params = node_set_parameters(task, sim, reward, disturbance, publish_clock)
    fleet = {'vehicles': count, 'first_vehicle': first}
    sim_params = params['simulator']
    sim_params['state_subscribers'] = sim_params.pop('odom_subscribers')
    return {name: dict(values, **fleet) for name, values in params.items()}


class FleetLink(PeerWaits):
    """The learner's side of one fleet: its node set (started per ``mode``, watched as the
    per-vehicle env watches its peers), the command publisher, the state and reward
    subscriptions and the reset clients. :meth:`reset` starts some vehicles' episodes and
    returns their initial states; :meth:`send` and :meth:`receive` are the two halves of a
    step of the whole fleet. A node that goes quiet is a NodeLost (quad_rl.processes). The
    fleet's nodes live in ``<prefix>/fleet_<index>``."""

    def __init__(self, index: int, count: int, task: HoverTaskConfig, sim: SimConfig,
                 reward: RewardConfig | None, mode: str, disturbance: dict | None = None,
                 step_timeout_s: float = 1.5, log_dir: Path | None = None,
                 publish_clock: bool = True, peer_timeout_s: float = 10.0,
                 prefix: str = ''):
        self.count, self.first = count, index * count
        namespace = prefix.rstrip('/') + fleet_namespace(index)
        self.step_timeout_s = step_timeout_s
        self.answer_timeout_s = max(5.0, 3 * step_timeout_s)
        self.layout = FleetLayout(self.first, count)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node('learner', context=self.context, namespace=namespace)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.complaints = Complaints(self.node)
        params = fleet_node_set_parameters(task, sim, reward, disturbance, self.first, count,
                                           publish_clock)
        self.peers = Peers(self.node, params, mode, self.executor,
                           None if log_dir is None else log_dir / namespace.strip('/'),
                           nodes=FLEET_NODES, executables=FLEET_EXECUTABLES)
        self._command_pub = self.node.create_publisher(JointState, FLEET_COMMAND, LOOP_QOS)
        self._episode_pub = self.node.create_publisher(String, FLEET_EPISODE, LOOP_QOS)
        self._starts = np.full(count, -1, np.int64)  # each vehicle's episode start stamp
        self._end_records = False
        self._state_sub = self.node.create_subscription(
            MultiDOFJointState, FLEET_STATE, self._on_state, LOOP_SUB_QOS, raw=True)
        self._reward_sub = self.node.create_subscription(
            JointState, FLEET_REWARD, self._on_reward, LOOP_SUB_QOS, raw=True)
        self._resets = [self.node.create_client(SetParameters, name) for name in
                        [FLEET_REWARD_RESET] + ([FLEET_DISTURBANCE_RESET] if disturbance else [])
                        + [FLEET_RESET]]
        self._state: tuple | None = None  # (stamp, indices, poses, twists), the newest
        self._rewards: dict[int, tuple] = {}  # (indices, records) by stamp
        self._last_ns = 0  # every state is after it: a reset takes one control period
        self._stamp = -1  # the state the next command answers
        self._waiting: Future | None = None
        self._command: bytes | None = None
        self._poses, self._twists = np.zeros((count, 7)), np.zeros((count, 6))
        self._wait_for_peers(peer_timeout_s)

    def missing(self) -> list[str]:
        checks = [('fleet simulator state publisher', self._state_sub.get_publisher_count() > 0),
                  ('fleet simulator rotor_cmd subscriber',
                   self._command_pub.get_subscription_count() > 0),
                  ('fleet reward publisher', self._reward_sub.get_publisher_count() > 0)]
        checks += [(f'{c.srv_name} service', c.service_is_ready()) for c in self._resets]
        return [name for name, ok in checks if not ok]

    def _wait_for_peers(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.missing():
            if time.monotonic() > deadline:
                missing = ', '.join(self.missing())
                self.close()
                raise TimeoutError(f'fleet peers not matched after {timeout_s} s: missing '
                                   f'{missing}')
            self._spin(Future(), 0.02)

    def _on_state(self, data) -> None:
        try:
            state = self.layout.decode_state(data)
        except ValueError as exc:
            self.complaints.error(f'{FLEET_STATE} ignored: {exc}')
            return
        if not (np.isfinite(state[2]).all() and np.isfinite(state[3]).all()):
            self.complaints.error(f'{FLEET_STATE} at t={state[0] * 1e-9:.6f} s ignored: '
                                  'expected finite poses and twists')
            return
        # The first state newer than the last one is the simulator's answer: another that
        # comes after it (a rogue publisher's) never replaces it.
        if state[0] > self._last_ns and (self._state is None or self._state[0] <= self._last_ns):
            self._state = state
            self._check_complete()

    def _on_reward(self, data) -> None:
        try:
            stamp, indices, records = self.layout.decode_reward(data)
        except ValueError as exc:
            self.complaints.error(f'{FLEET_REWARD} ignored: {exc}')
            return
        self._rewards.setdefault(stamp, (indices, records))
        self._check_complete()

    def _check_complete(self) -> None:
        if (self._waiting is not None and not self._waiting.done()
                and self._state is not None and self._state[0] in self._rewards):
            self._waiting.set_result(True)

    def _awaited(self) -> str:
        if self._state is None or self._state[0] <= self._last_ns:
            return f'the fleet state after t={max(self._last_ns, 0) * 1e-9:.3f} s'
        return f'the fleet reward for t={self._state[0] * 1e-9:.3f} s'

    def _await_state(self, indices, resend=None):
        """Wait (``self._waiting`` set) for the newest state and its reward; they must list
        ``indices``. Returns (poses, twists, reward records), rows in that order."""
        self._check_complete()
        self._wait(self._waiting, self._awaited, resend)
        t, got, poses, twists = self._state
        reward_indices, records = self._rewards.pop(t)
        for old in [k for k in self._rewards if k < t]:
            del self._rewards[old]
        if list(got) != list(indices) or list(reward_indices) != list(indices):
            raise RuntimeError(f'the fleet state at t={t * 1e-9:.6f} s lists vehicles {got} '
                               f'and its reward {reward_indices}: expected {list(indices)}')
        self._last_ns = self._stamp = t
        self._poses[list(indices)], self._twists[list(indices)] = poses, twists
        return poses, twists, records

    def reset(self, indices, seeds, episodes, positions, after_stamp_ns: int | None = None):
        """Start the episodes of vehicles ``indices`` (the observers first, then the
        simulator); returns their initial (poses, twists, reward records). A restarted
        simulator is given ``after_stamp_ns``, the newest stamp its peers saw, to go on
        from."""
        # A recorder (or monitor) that joined gets the commands from the episodes' first.
        wait_for_known_subscribers(self.node, (self._command_pub,))
        # The observers together, then the simulator, whose state starts the episodes.
        stages = [[(c, fleet_reset_request(indices, seeds, episodes))
                   for c in self._resets[:-1]],
                  [(self._resets[-1], fleet_reset_request(indices, seeds, episodes, positions,
                                                          after_stamp_ns))]]
        done, calls = call_in_order(self.node, stages, self.answer_timeout_s, 3)
        try:
            self._wait(done, 'the answers of the fleet reset services', busy_s=2.0,
                       timeout_s=len(stages) * 3 * self.answer_timeout_s + 1.0)
        finally:
            if not done.done():
                for call in calls:
                    call.cancel()
        self._waiting = Future()
        done.result()
        try:
            got = self._await_state(indices)
        except TimeoutError as exc:
            raise StartMissed(str(exc)) from None
        self._starts[list(indices)] = self._stamp
        return got

    def cut_short(self, reason: str) -> None:
        """Publish the end record of every running episode of the fleet (a node went quiet),
        so the bag shows their outcome."""
        running = [i for i in range(self.count) if self._starts[i] >= 0]
        if running:
            self._episode_pub.publish(String(data=json.dumps({
                'vehicles': [self.layout.vehicles[i] for i in running],
                'start_stamp_ns': [int(self._starts[i]) for i in running],
                'end_stamp_ns': int(max(self._last_ns, self._starts.max())),
                'outcome': 'cut short', 'reason': reason})))
            self._starts[:] = -1
            self._end_records = True

    def last_state(self, vehicle: int) -> tuple:
        """(pose, twist) of a vehicle's newest state the learner took."""
        return self._poses[vehicle], self._twists[vehicle]

    def recover(self, policy: str, node_wait_s: float) -> int | None:
        """After a NodeLost (``policy`` wait or restart): wait for the lost nodes to answer
        again (restarting first those started here, with restart); returns the stamp a
        restarted simulator must go on from, else None. NodeLost if one does not come back."""
        back = self.peers.await_return(policy, node_wait_s, lambda t: self._spin(Future(), t),
                                       self.context.ok)
        seen = self.forget_pending()
        return seen if 'simulator' in back else None

    def forget_pending(self) -> int:
        """Drop the state and rewards awaited (a node lost, or a start missed); returns the
        newest stamp seen, which a simulator reset again must go on from."""
        seen = max([self._last_ns] + ([self._state[0]] if self._state is not None else []))
        self._state, self._waiting = None, None
        self._rewards.clear()
        return seen

    def send(self, rad_s: np.ndarray) -> None:
        """Publish every vehicle's rotor speeds (K, 4) for the current state."""
        self._waiting = Future()
        self._command = self.layout.command.encode(self._stamp, rad_s.ravel().tolist())
        self._command_pub.publish(self._command)

    def receive(self):
        """Wait for the whole fleet's next state and rewards: (poses, twists, records)."""
        command = self._command
        return self._await_state(range(self.count),
                                 resend=lambda: self._command_pub.publish(command))

    def close(self) -> None:
        if self.node is not None and self._end_records and self.context.ok():
            # An end record must reach the recorder before this node goes (Fast DDS acks on
            # its heartbeat period, so this may take the whole second).
            self._episode_pub.wait_for_all_acked(Duration(seconds=1.0))
        if self.node is not None:
            self.peers.close()
            self.executor.shutdown()
            self.node.destroy_node()
            self.node = None
            rclpy.try_shutdown(context=self.context)


class FleetVecEnv(VecEnv):
    """F fleets as one VecEnv of F K envs: ``step_async`` publishes every fleet's command,
    ``step_wait`` gathers every fleet's states and rewards, then resets the vehicles whose
    episode ended (each fleet in one call for all of its ended vehicles), with
    ``terminal_observation`` in the info and the reset observation returned, as SB3's
    DummyVecEnv does. Env i draws its starts from its own generator, seeded by the i-th seed
    of :meth:`seed`, in the in-process env's order (the start, then the simulator seed)."""

    def __init__(self, links: list[FleetLink], task: HoverTaskConfig, sim: SimConfig,
                 reward_mode: str, on_node_loss: str = 'stop', node_wait_s: float = 30.0):
        if on_node_loss not in NODE_LOSS_POLICIES:
            raise ValueError(f'on_node_loss={on_node_loss!r} is invalid: expected one of '
                             f'{NODE_LOSS_POLICIES}')
        self.links = links
        self.on_node_loss, self.node_wait_s = on_node_loss, node_wait_s
        self.tasks = [HoverTask(task, sim) for link in links for _ in range(link.count)]
        self.reward_mode = reward_mode
        n = len(self.tasks)
        self.render_mode = None
        super().__init__(n, self.tasks[0].observation_space, self.tasks[0].action_space)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._episodes = [-1] * n
        self._steps = np.zeros(n, np.int64)
        self._obs = np.zeros((n,) + self.observation_space.shape, np.float32)
        self._actions = None
        self._slices = []
        start = 0
        for link in links:
            self._slices.append(range(start, start + link.count))
            start += link.count

    def _draw(self, env: int) -> tuple[np.ndarray, int]:
        """The next episode's start and simulator seed of env ``env`` (HoverEnv's order)."""
        seed = self._seeds[env]
        if seed is not None or self._rngs[env] is None:
            self._rngs[env] = seeding.np_random(seed)[0]
        rng = self._rngs[env]
        self._episodes[env] += 1
        return self.tasks[env].start_position(rng), int(rng.integers(2**31))

    def _reset_fleets(self, ended: list[list[int]]) -> None:
        """Reset the envs listed per fleet, setting their observations and reset infos. A
        fleet that lost a node first gets it back (on_node_loss wait or restart)."""
        for link, envs in zip(self.links, ended):
            if not envs:
                continue
            drawn = [self._draw(i) for i in envs]
            local = [i - link.first for i in envs]
            after = None
            for attempt in range(3):
                try:
                    if link.peers.lost:
                        after = link.recover(self.on_node_loss, self.node_wait_s)
                    poses, twists, _ = link.reset(local, [s for _, s in drawn],
                                                  [self._episodes[i] for i in envs],
                                                  [p.tolist() for p, _ in drawn], after)
                    break
                except NodeLost as exc:
                    self._lost(link, exc, stop=attempt == 2)
                except StartMissed as exc:
                    if attempt == 2:
                        raise
                    link.node.get_logger().warning(f'{exc}: resetting again to the same starts')
                    after = link.forget_pending()
            for row, i in enumerate(envs):
                state = state_of(poses[row], twists[row])
                task = self.tasks[i]
                task.reset()
                self._steps[i] = 0
                self._obs[i] = task.observe(state)
                self.reset_infos[i] = task.info(state)

    def reset(self):
        self._reset_fleets([list(s) for s in self._slices])
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions) -> None:
        actions = np.asarray(actions)
        if not np.all(np.isfinite(actions)):
            raise ValueError(f'actions={actions.tolist()} are invalid: expected finite numbers '
                             'in [-1, 1]')
        self._actions = actions

    def step_wait(self):
        for link, envs in zip(self.links, self._slices):
            link.send(np.array([self.tasks[i].rotor_speeds_rad_s(self._actions[i])
                                for i in envs]))
        rewards = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, bool)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        ended: list[list[int]] = []
        for link, envs in zip(self.links, self._slices):
            ended.append([])
            try:
                poses, twists, records = link.receive()
            except NodeLost as exc:
                link.cut_short(str(exc))
                self._lost(link, exc)
                for i in envs:  # every episode of the fleet is cut short
                    infos[i] = dict(self.tasks[i].info(state_of(*link.last_state(i - link.first))),
                                    env_reward=0.0, cut_short=', '.join(exc.nodes),
                                    terminal_observation=self._obs[i].copy())
                    infos[i]['TimeLimit.truncated'] = True
                    dones[i] = True
                    ended[-1].append(i)
                continue
            for row, i in enumerate(envs):
                task, state = self.tasks[i], state_of(poses[row], twists[row])
                self._steps[i] += 1
                terminated = task.terminated(state)
                truncated = not terminated and self._steps[i] >= task.max_steps
                info = task.info(state)
                info['env_reward'] = float(records[row, _ENV_REWARD])
                if self.reward_mode in ATTENTION_MODES:
                    info['reward_weights'] = records[row, _WEIGHTS].copy()
                    info['reward_q'] = records[row, _Q].copy()
                self._obs[i] = task.observe(state, self._actions[i])
                rewards[i] = task.reward(records[row, _REWARD], terminated)
                dones[i] = terminated or truncated
                info['TimeLimit.truncated'] = truncated and not terminated
                if dones[i]:
                    info['terminal_observation'] = self._obs[i].copy()
                    ended[-1].append(i)
                infos[i] = info
        self._reset_fleets(ended)
        return self._obs.copy(), rewards, dones, infos

    def _lost(self, link: FleetLink, exc: NodeLost, stop: bool = False) -> None:
        """A fleet's node went quiet: raise it (on_node_loss stop, or ``stop``), else say
        that the fleet's episodes are cut short and its next reset waits for the node."""
        log = link.node.get_logger()
        if self.on_node_loss == 'stop' or stop:
            log.error(f'{exc}: stopping')
            raise exc
        log.error(f'{exc}: the fleet\'s episodes are cut short; its next reset waits up to '
                  f'{self.node_wait_s:g} s for it to answer again '
                  f'(on_node_loss={self.on_node_loss})')

    def close(self) -> None:
        for link in self.links:
            link.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        raise AttributeError(f'a fleet VecEnv has no per-env method {method_name!r}')

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


def fleet_vec_env(cfg: TrainConfig, log_dir: Path | None = None) -> FleetVecEnv:
    """The training envs of a fleet run: ``n_envs / fleet_size`` fleets of ``fleet_size``
    vehicles, started per ``cfg.graph``; the first fleet's simulator is the graph's /clock."""
    task, sim, reward = cfg.configs()
    links: list[FleetLink] = []
    try:
        for j in range(cfg.n_envs // cfg.fleet_size):
            links.append(FleetLink(j, cfg.fleet_size, task, sim, reward, cfg.graph,
                                   cfg.disturbance or None, cfg.step_timeout_s, log_dir,
                                   publish_clock=j == 0, peer_timeout_s=cfg.peer_timeout_s))
    except BaseException:
        for link in links:
            link.close()
        raise
    return FleetVecEnv(links, task, sim, reward.mode if reward else 'env', cfg.on_node_loss,
                       cfg.node_wait_s)
