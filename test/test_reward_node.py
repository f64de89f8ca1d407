"""The reward node over real topics, in an isolated domain: every mode against the ROS-free
core, the reset protocol, the description topic, learned weights, and the installed executable
beside the simulator and controller processes."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import threading
import time
import uuid

import numpy as np
import pytest
import torch
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from quad_rl.config import ConfigError, episode_seed
from quad_rl.sim.flight import fly
from quad_rl.processes import node_processes
from quad_rl.ros.graph import node_executable, params_args
from quad_rl.sim.physics import QuadrotorSim, SimConfig
from quad_rl.control.pid_control import CascadedPid, PidConfig
from quad_rl.control.reward import MODES, MultiPidReward, RewardConfig, RewardOutput
from quad_rl.ros.nodes.reward import RewardNode
from quad_rl.ros.protocol import (LATCHED_QOS, LOOP_QOS, REWARD_NAMES, parameter, reward_values,
                                  stamp_ns)

# Small learned-mode buffers, so a few dozen steps already run several Adam updates.
LEARNED_FAST = {'learned_horizon_steps': 5, 'learned_batch_size': 8, 'learned_update_every': 8}


pytestmark = pytest.mark.usefixtures('one_torch_thread')


def values_of(out: RewardOutput) -> list[float]:
    return [out.reward, out.env_reward, *out.q_values.tolist(), *out.weights.tolist()]


def wobble(n: int, seed: int) -> np.ndarray:
    """An approach to the target with noise: positions (n, 3), m."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None]
    start = np.array([0.4, -0.3, 0.2]) + rng.uniform(-0.2, 0.2, 3)
    return np.array([0.0, 0.0, 1.0]) + (start - [0.0, 0.0, 1.0]) * 0.9 ** t \
        + rng.normal(0.0, 0.01, (n, 3))


class Probe(Node):
    """Plays the simulator's and the learner's side: publishes odom, records every odom and
    reward it receives in arrival order, and the descriptions."""

    def __init__(self, context, **kwargs):
        super().__init__('reward_probe', context=context, **kwargs)
        self.events: list[tuple[str, int, list[float]]] = []
        self.rewards: dict[int, list[float]] = {}
        self.descriptions: list[dict] = []
        self.expected = 0
        self.done = Future()
        self.odom_pub = self.create_publisher(Odometry, 'odom', LOOP_QOS)
        self.odom_sub = self.create_subscription(Odometry, 'odom', self._on_odom, LOOP_QOS)
        self.reward_sub = self.create_subscription(JointState, 'reward', self._on_reward,
                                                   LOOP_QOS)
        self.create_subscription(String, 'reward/description',
                                 lambda m: self.descriptions.append(json.loads(m.data)),
                                 LATCHED_QOS)
        self.reset_client = self.create_client(SetParameters, 'reward/reset')

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.events.append(('odom', stamp_ns(msg.header.stamp), [p.x, p.y, p.z]))

    def _on_reward(self, msg: JointState) -> None:
        t = stamp_ns(msg.header.stamp)
        values = list(reward_values(msg).values())
        self.events.append(('reward', t, values))
        self.rewards[t] = values
        if self.expected and len(self.rewards) >= self.expected and not self.done.done():
            self.done.set_result(True)

    def odoms(self) -> list[tuple[int, list[float]]]:
        return [(t, v) for kind, t, v in self.events if kind == 'odom']


class Graph:
    """A RewardNode and a Probe on one executor in this process, talking over DDS."""

    def __init__(self, context, namespace: str, **params):
        self.node = RewardNode(context=context, namespace=namespace, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.probe = Probe(context, namespace=namespace)
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.stamp = 1_000_000_000
        self.closed = False
        self.wait_until(lambda: self.probe.reset_client.service_is_ready()
                        and self.probe.reward_sub.get_publisher_count() > 0
                        and self.probe.descriptions, 'discovery')

    def spin_for(self, seconds: float) -> None:
        self.executor.spin_until_future_complete(Future(), timeout_sec=seconds)

    def wait_until(self, condition, what: str, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            self.spin_for(0.01)

    def send(self, position) -> list[float]:
        """Publish one state and return its reward's values."""
        self.stamp += 1_000_000_000 // 30
        self.publish(self.stamp, position)
        stamp = self.stamp
        self.wait_until(lambda: stamp in self.probe.rewards, f'the reward stamped {stamp}')
        return self.probe.rewards[stamp]

    def publish(self, stamp: int, position) -> None:
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        p = msg.pose.pose.position
        p.x, p.y, p.z = (float(v) for v in position)
        self.probe.odom_pub.publish(msg)

    def reset(self, **params):
        future = self.probe.reset_client.call_async(SetParameters.Request(
            parameters=[parameter(k, v) for k, v in params.items()]))
        self.executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done(), 'reward/reset did not answer'
        return future.result().results[0]

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.executor.shutdown()
        self.probe.destroy_node()
        self.node.destroy_node()


@pytest.fixture
def namespace() -> str:
    # Concurrent test runs on this machine may draw the same random domain; a namespace of
    # our own keeps their odom and services apart from ours.
    return f'/reward_test_{uuid.uuid4().hex[:12]}'


@pytest.fixture
def graph(rclpy_context, namespace):
    graphs = []

    def make(**params) -> Graph:
        graphs.append(Graph(rclpy_context, namespace, **params))
        return graphs[-1]
    yield make
    for g in graphs:
        g.close()


def test_reward_executable_is_installed():
    path = node_executable('reward')
    assert path.parent.parts[-2:] == ('lib', 'quad_rl') and path.stat().st_mode & 0o111


# Every mode, and the attention that attends (its two parameters set over ROS parameters).
FOCUSED = {'attention_tokens': 'pid_terms', 'attention_focus': 2.0}


@pytest.mark.parametrize('mode, extra', [(mode, {}) for mode in MODES] + [('learned', FOCUSED)])
def test_each_mode_over_topics_equals_the_core_exactly(graph, mode, extra):
    params = {'mode': mode, **(LEARNED_FAST if mode == 'learned' else {}), **extra}
    g = graph(**params)
    reference = MultiPidReward(RewardConfig(**params))
    received, expected = [], []
    for episode, n in enumerate((25, 20)):
        assert g.reset(seed=3, episode=episode).successful
        reference.reset()
        updates_at_reset = reference.learner.updates if reference.learner else None
        for position in wobble(n, seed=episode):
            received.append(g.send(position))
            expected.append(values_of(reference.step(position)))
    assert received == expected  # exactly: same core, same inputs, float64 on the wire
    assert g.probe.descriptions[-1]['mode'] == mode
    assert g.probe.descriptions[-1]['reset'] == {'seed': 3, 'episode': 1}
    if mode == 'learned':
        # Published at the reset: the updates up to the end of the first episode.
        assert 0 < updates_at_reset < reference.learner.updates
        assert g.probe.descriptions[-1]['learned_updates'] == updates_at_reset


def test_the_description_is_latched_for_late_joiners_and_names_the_mode(graph, rclpy_context,
                                                                        namespace):
    g = graph(mode='softmin', softmin_temperature=0.25)
    g.reset(seed=0, episode=0)
    late = Node('late_joiner', context=rclpy_context, namespace=namespace)
    seen: list[dict] = []
    late.create_subscription(String, 'reward/description',
                             lambda m: seen.append(json.loads(m.data)), LATCHED_QOS)
    g.executor.add_node(late)
    try:
        g.wait_until(lambda: seen, 'the latched description')
    finally:
        g.executor.remove_node(late)
        late.destroy_node()
    assert len(seen) == 1  # depth 1: only the latest, made at the reset
    assert seen[0]['mode'] == 'softmin' and seen[0]['reset'] == {'seed': 0, 'episode': 0}
    assert seen[0]['parameters']['softmin_temperature'] == 0.25
    assert seen[0]['parameters'] == dataclasses.asdict(
        RewardConfig(mode='softmin', softmin_temperature=0.25))
    assert g.probe.descriptions[0]['reset'] is None  # the one published at start


def test_a_state_that_is_not_finite_gets_no_reward_and_the_node_goes_on(graph):
    g = graph(mode='mean_pid')
    reference = MultiPidReward(RewardConfig(mode='mean_pid'))
    assert g.send([0.1, 0.0, 0.9]) == values_of(reference.step([0.1, 0.0, 0.9]))
    last = g.stamp
    g.stamp += 1_000_000_000 // 30
    g.publish(g.stamp, [float('nan'), 0.0, 1.0])
    g.spin_for(0.3)
    old = last - 1  # older than the last state: ignored
    g.publish(old, [0.0, 0.0, 1.0])
    g.spin_for(0.3)
    assert g.stamp not in g.probe.rewards and old not in g.probe.rewards
    # A broken state does not use its stamp up: the good one with the same stamp (the
    # simulator's, after a rogue's NaN) gets its reward.
    g.publish(g.stamp, [0.0, 0.1, 1.0])
    g.wait_until(lambda: g.stamp in g.probe.rewards, 'the reward of the good state')
    assert g.probe.rewards[g.stamp] == values_of(reference.step([0.0, 0.1, 1.0]))
    assert g.send([0.0, 0.2, 1.0]) == values_of(reference.step([0.0, 0.2, 1.0]))
    assert len(g.probe.rewards) == 3
    assert g.node.context.ok()


def test_reset_rejects_unknown_or_bad_parameters_and_parameters_are_fixed(graph):
    g = graph(mode='env')
    result = g.reset(seed=1, position_m=[0.0, 0.0, 1.0])
    assert not result.successful and 'position_m' in result.reason
    result = g.reset(episode=-1)
    assert not result.successful and 'episode' in result.reason
    assert g.reset().successful and g.probe.descriptions[-1]['reset'] == {
        'seed': None, 'episode': None}
    results = g.node.set_parameters([Parameter('mode', value='softmin')])
    assert not results[0].successful and 'mode' in results[0].reason
    assert g.node.get_parameter('mode').value == 'env'


def test_a_reset_waits_for_reward_subscribers_so_a_late_one_gets_the_first_reward(
        graph, namespace):
    """reward_subscribers=2: the probe, and a subscriber made 0.3 s into the reset. The
    episode's first state, published as soon as the reset has answered, reaches both; without
    the wait the reset answers at once and the late subscriber misses the first reward."""
    import rclpy
    g = graph(mode='mean_pid', reward_subscribers=2)
    context = rclpy.Context()
    rclpy.init(context=context)
    stamps: list[int] = []
    nodes: list[Node] = []

    def join() -> None:
        nodes.append(Node('late_listener', context=context, namespace=namespace))
        nodes[0].create_subscription(JointState, 'reward', lambda m: stamps.append(
            stamp_ns(m.header.stamp)), LOOP_QOS)
    joiner = threading.Timer(0.3, join)
    try:
        joiner.start()
        future = g.probe.reset_client.call_async(SetParameters.Request())
        g.executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done() and future.result().results[0].successful
        g.send([0.1, 0.0, 0.9])
        joiner.join()
        executor = EventsExecutor(context=context)
        executor.add_node(nodes[0])
        deadline = time.monotonic() + 3.0
        while not stamps and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
        assert stamps == [g.stamp]
    finally:
        joiner.join()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_bad_weights_file_is_a_one_line_config_error(rclpy_context, tmp_path):
    path = tmp_path / 'attention.pt'
    path.write_bytes(b'not a torch file')
    with pytest.raises(ConfigError) as info:
        RewardNode(context=rclpy_context, parameter_overrides=[
            Parameter('mode', value='learned'), Parameter('weights_path', value=str(path))])
    assert 'weights_path' in str(info.value) and '\n' not in str(info.value)
    frozen = MultiPidReward(RewardConfig(mode='frozen')).state_dict()
    torch.save(frozen, path)  # another mode's state
    with pytest.raises(ConfigError, match='weights_path=.* mode'):
        RewardNode(context=rclpy_context, parameter_overrides=[
            Parameter('mode', value='learned'), Parameter('weights_path', value=str(path))])


def test_learned_weights_are_saved_on_shutdown_and_resume_bit_for_bit(graph, tmp_path):
    path = tmp_path / 'run' / 'attention.pt'
    params = {'mode': 'learned', 'weights_path': str(path), **LEARNED_FAST}
    cfg = RewardConfig(**{k: v for k, v in params.items() if k != 'weights_path'})
    reference = MultiPidReward(cfg)
    positions = wobble(60, seed=7)
    first = graph(**params)
    assert not path.exists()
    got = [first.send(p) for p in positions[:37]]  # mid-episode: pending targets are saved
    want = [values_of(reference.step(p)) for p in positions[:37]]
    first.close()
    assert path.exists() and not list(path.parent.glob('.*tmp'))
    second = graph(**params)
    assert second.node.reward.learner.updates == reference.learner.updates > 0
    # The file holds the attention and the learner, not the evaluators' integral and last
    # position: a restarted node starts those afresh.
    reference.evaluator.reset()
    got += [second.send(p) for p in positions[37:]]
    want += [values_of(reference.step(p)) for p in positions[37:]]
    assert got == want


def test_a_bad_mode_exits_2_with_one_error_line_naming_mode(ros_env):
    proc = subprocess.run([str(node_executable('reward'))] + params_args(
        overrides={'mode': 'attention'}), env=ros_env, capture_output=True, text=True,
        timeout=30)
    errors = [line for line in proc.stderr.splitlines() if 'ERROR' in line]
    assert proc.returncode == 2
    assert len(errors) == 1 and "mode='attention' is invalid" in errors[0], proc.stderr
    assert 'Traceback' not in proc.stderr


def in_process_rewards(cfg: RewardConfig, sim_params: dict, episodes: int, steps: int):
    """The in-process twin of the graph: positions of each episode and their rewards."""
    sim = QuadrotorSim(SimConfig(**sim_params))
    pid = CascadedPid(PidConfig(), sim.cfg)
    reward = MultiPidReward(cfg)
    positions, rewards = [], []
    for episode in range(episodes):
        # The simulator node draws episode e of run seed s with episode_seed(s, e).
        flight = fly(sim, pid, steps, seed=episode_seed(0, episode))
        reward.reset()
        positions.append(flight)
        rewards += [values_of(reward.step(p)) for p in flight]
    sim.close()
    return np.concatenate(positions), np.array(rewards), reward


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['frozen', 'learned'])
def test_rewards_over_the_process_graph_match_the_in_process_flight(
        ros_env, rclpy_context, namespace, tmp_path, mode):
    episodes, steps = 2, 45
    sim_params = {'initial_position_m': [0.0, 0.0, 0.8], 'initial_position_noise_m': 0.3}
    reward_params = {'mode': mode, **(LEARNED_FAST if mode == 'learned' else {})}
    weights = tmp_path / 'attention.pt'
    node_params = dict(reward_params, **({'weights_path': str(weights)}
                                         if mode == 'learned' else {}))
    ctrl_params = {'episodes': episodes, 'episode_steps': steps, 'reset_reward': True}
    expected = episodes * (steps + 1)
    probe = Probe(rclpy_context, namespace=namespace)
    probe.expected = expected
    executor = EventsExecutor(context=rclpy_context)
    executor.add_node(probe)

    def spin_until(condition, what: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f'timed out waiting for {what} (logs in ' \
                f'{tmp_path})'
            executor.spin_until_future_complete(probe.done, timeout_sec=0.05)

    commands = [[str(node_executable(name))] + params_args(overrides=params,
                                                           namespace=namespace)
                for name, params in (('simulator', sim_params), ('reward', node_params),
                                     ('controller', ctrl_params))]
    ctrl_cmd = commands.pop()
    try:
        with node_processes(commands, ros_env, tmp_path):
            spin_until(lambda: probe.odom_sub.get_publisher_count() > 0
                       and probe.reward_sub.get_publisher_count() > 0, 'simulator and reward',
                       15.0)
            with node_processes([ctrl_cmd], ros_env, tmp_path) as (ctrl,):
                spin_until(lambda: probe.done.done() or ctrl.poll() is not None,
                           'the flight', 30.0)
                status = ctrl.wait(timeout=10.0)
                # The controller may exit before the last reward reached the probe.
                deadline = time.monotonic() + 2.0
                while not probe.done.done() and time.monotonic() < deadline:
                    executor.spin_until_future_complete(probe.done, timeout_sec=0.05)
    finally:
        executor.shutdown()
        probe.destroy_node()
    assert status == 0, (tmp_path / 'controller.log').read_text()
    assert probe.done.done(), (f'{len(probe.rewards)}/{expected} rewards, '
                               f'{len(probe.odoms())} odoms received; logs in {tmp_path}')

    odoms = probe.odoms()
    order = {(kind, t): i for i, (kind, t, _) in enumerate(probe.events)}
    assert len(odoms) == len(probe.rewards) == expected
    assert sorted(probe.rewards) == [t for t, _ in odoms]  # one reward per state, same stamps
    assert all(order[('reward', t)] > order[('odom', t)] for t, _ in odoms)

    received = np.array([probe.rewards[t] for t, _ in odoms])
    positions = np.array([p for _, p in odoms])
    twin_positions, twin_rewards, twin = in_process_rewards(
        RewardConfig(**reward_params), sim_params, episodes, steps)
    apart = np.flatnonzero(np.max(np.abs(positions - twin_positions), axis=1) > 1e-9)
    assert apart.size == 0, f'states {apart.tolist()} differ from the in-process flight'
    assert np.max(np.abs(received - twin_rewards)) <= 1e-9
    # The core fed the positions the graph saw, with a reset at each episode start, gives
    # exactly what the node sent.
    reference = MultiPidReward(RewardConfig(**reward_params))
    exact = []
    for i, position in enumerate(positions):
        if i % (steps + 1) == 0:
            reference.reset()
        exact.append(values_of(reference.step(position)))
    assert received.tolist() == exact
    assert received.shape[1] == len(REWARD_NAMES)
    if mode == 'learned':
        # Saved on SIGINT: the same attention the in-process twin learned.
        assert twin.learner.updates > 0
        state = torch.load(weights, weights_only=True)
        assert state['learner']['updates'] == twin.learner.updates
        for key, value in twin.attention.state_dict().items():
            assert torch.equal(state['attention'][key], value), key
