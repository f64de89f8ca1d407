"""The hover env over the ROS graph returns what the in-process env returns, step for step."""

from __future__ import annotations

import time

import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.control.reward import RewardConfig
from quad_rl.ros.lockstep_env import LockstepHoverEnv, LockstepVecEnv
from waits import wait_for

TASK = HoverTaskConfig(episode_s=1.5)
REWARD = RewardConfig(mode='frozen')


def rollout(env, seeds) -> list[np.ndarray]:
    """Observations, rewards and episode ends of a fixed open-loop action sequence."""
    rows = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        rows.append(obs.astype(float))
        for k in range(1000):
            # A climb-and-sink with a little differential thrust: it tilts, but slowly
            # enough that the episodes run to the time limit.
            action = 0.3 * np.sin(0.2 * k) + 0.01 * np.sin(0.3 * k + np.arange(4))
            obs, reward, terminated, truncated, _ = env.step(action)
            rows.append(np.concatenate([obs, [reward, terminated, truncated]]))
            if terminated or truncated:
                break
    return rows


def graph_rollout(seeds, **env_kwargs) -> list[np.ndarray]:
    """rollout() of a LockstepHoverEnv made with ``env_kwargs``, closed after it."""
    env = LockstepHoverEnv(**env_kwargs)
    try:
        return rollout(env, seeds)
    finally:
        env.close()


def assert_same(rows, twin) -> None:
    assert len(rows) == len(twin)
    for a, b in zip(rows, twin):
        assert np.max(np.abs(a - b)) <= 1e-9


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['composed', 'processes'])
def test_graph_env_matches_the_in_process_env_across_resets(ros_env, ros_namespace, mode,
                                                            tmp_path):
    seeds = [11, 12, 13]
    twin = rollout(HoverEnv(TASK, reward=REWARD), seeds)
    env = LockstepHoverEnv(TASK, reward=REWARD, mode=mode, namespace=ros_namespace,
                           log_dir=tmp_path)
    try:
        rows = rollout(env, seeds)
    finally:
        env.close()
    assert len(twin) > 3 * 30  # several steps per episode, so the comparison means something
    assert_same(rows, twin)


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['composed', 'processes'])
def test_with_disturbances_the_graph_env_still_matches(ros_env, ros_namespace, mode, tmp_path):
    # A force and a wind model, so both channels and their seeding cross the wire.
    disturbance = {'models': ['gaussian', 'arma_wind'], 'gaussian': {'sigma_n': [0.02] * 3}}
    seeds = [31, 32]
    twin = rollout(HoverEnv(TASK, reward=REWARD, disturbance=disturbance), seeds)
    calm = rollout(HoverEnv(TASK, reward=REWARD), seeds)
    rows = graph_rollout(seeds, task=TASK, reward=REWARD, mode=mode, namespace=ros_namespace,
                         log_dir=tmp_path, disturbance=disturbance)
    assert np.max(np.abs(twin[5][:3] - calm[5][:3])) > 1e-4  # the disturbance acts
    assert_same(rows, twin)


class MissTheNextStart(dict):
    """The env's rewards by stamp, losing the reward of the first state after it is armed: what
    a reward node that has not yet matched a (re)joined simulator does to an episode's start."""

    armed = False

    def setdefault(self, stamp, reward):
        if self.armed:
            self.armed = False
            return reward
        return super().setdefault(stamp, reward)


@pytest.mark.slow
def test_a_start_whose_reward_was_missed_is_reset_again_to_the_same_start(
        ros_env, ros_namespace, tmp_path):
    # Found on a loaded machine: a restarted simulator's first state reached the learner, not
    # the reward node (whose side of discovery was not done), and the run stopped with a
    # TimeoutError although every peer answered. The reset is made again, and the episode is
    # the in-process one still.
    seeds = [21, 22]
    twin = rollout(HoverEnv(TASK, reward=REWARD), seeds)
    env = LockstepHoverEnv(TASK, reward=REWARD, mode='composed', namespace=ros_namespace,
                           log_dir=tmp_path)
    try:
        env._rewards = MissTheNextStart()
        first = rollout(env, seeds[:1])
        env._rewards.armed = True
        rows = first + rollout(env, seeds[1:])
        assert not env._rewards.armed  # the second episode's first reward was lost
    finally:
        env.close()
    assert_same(rows, twin)


@pytest.mark.slow
def test_a_randomized_vehicle_and_the_error_integral_match_over_the_graph(
        ros_env, ros_namespace, tmp_path):
    # The simulator node draws each episode's vehicle from the seed it is reset with, as the
    # in-process simulator does; the error integral is the task's, on both sides.
    task = HoverTaskConfig(episode_s=1.0, error_integral_clip_m_s=0.5)
    sim = SimConfig(mass_randomization=0.1, thrust_randomization=0.05, drag_randomization=0.3)
    seeds = [41, 42]
    twin = rollout(HoverEnv(task, sim, reward=REWARD), seeds)
    nominal = rollout(HoverEnv(task, reward=REWARD), seeds)
    rows = graph_rollout(seeds, task=task, sim=sim, reward=REWARD, mode='composed',
                         namespace=ros_namespace, log_dir=tmp_path)
    assert np.max(np.abs(twin[5][:3] - nominal[5][:3])) > 1e-4  # the randomization acts
    assert_same(rows, twin)


@pytest.mark.slow
def test_two_namespaced_graphs_each_match_their_own_twin(ros_env, ros_namespace):
    envs = [LockstepHoverEnv(TASK, reward=REWARD, mode='composed',
                             namespace=f'{ros_namespace}/quad_{i}') for i in range(2)]
    try:
        # Interleaved steps: the graphs share one domain and must not cross.
        seeds = {0: 21, 1: 22}
        twins = {i: HoverEnv(TASK, reward=REWARD) for i in range(2)}
        obs = {i: envs[i].reset(seed=seeds[i])[0] for i in range(2)}
        ref = {i: twins[i].reset(seed=seeds[i])[0] for i in range(2)}
        for k in range(40):
            for i in range(2):
                action = 0.2 * np.cos(0.1 * k + i + np.arange(4))
                obs[i], r, *_ = envs[i].step(action)
                ref[i], r_ref, *_ = twins[i].step(action)
                assert np.max(np.abs(obs[i] - ref[i])) <= 1e-9 and abs(r - r_ref) <= 1e-9
        assert not np.allclose(obs[0], obs[1])
    finally:
        for env in envs:
            env.close()


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['composed', 'processes'])
def test_the_vectorized_graph_env_matches_three_in_process_envs(ros_env, ros_namespace, mode,
                                                                tmp_path):
    # Short episodes the actions end by tilting too far, and a disturbance: auto-resets, the
    # termination penalty, per-env seeds and both channels cross the wire while three graphs
    # step at once.
    task = HoverTaskConfig(episode_s=0.5, termination_penalty=3.0)
    disturbance = {'models': ['gaussian'], 'gaussian': {'sigma_n': [0.02] * 3}}

    # Parity, not fault detection: six node processes on a loaded 2-core machine may answer a
    # liveness probe late (a reward node that is inside its reset callback is deaf for up to
    # 2 s), so the probes get more time than the default 1.5 s.
    def graph(i: int):
        return lambda: LockstepHoverEnv(task, reward=REWARD, mode=mode, log_dir=tmp_path,
                                        namespace=f'{ros_namespace}/quad_{i}',
                                        disturbance=disturbance, step_timeout_s=5.0)
    vec = LockstepVecEnv([graph(i) for i in range(3)])
    twin = DummyVecEnv([lambda: HoverEnv(task, reward=REWARD, disturbance=disturbance)
                        for _ in range(3)])
    try:
        vec.seed(7)
        twin.seed(7)
        obs, ref = vec.reset(), twin.reset()
        assert np.array_equal(obs, ref) and not np.array_equal(obs[0], obs[1])
        ends, terminations = np.zeros(3, int), 0
        for k in range(60):
            actions = 0.3 * np.sin(0.2 * k + np.arange(12).reshape(3, 4))
            obs, rewards, dones, infos = vec.step(actions)
            ref, ref_rewards, ref_dones, ref_infos = twin.step(actions)
            assert np.array_equal(obs, ref) and np.array_equal(rewards, ref_rewards)
            assert np.array_equal(dones, ref_dones)
            for info, ref_info in zip(infos, ref_infos):
                assert ('terminal_observation' in info) == ('terminal_observation' in ref_info)
                if 'terminal_observation' in ref_info:
                    assert np.array_equal(info['terminal_observation'],
                                          ref_info['terminal_observation'])
            ends += dones
            terminations += sum(d and not i['TimeLimit.truncated'] for d, i in zip(dones, infos))
        assert np.all(ends >= 3) and terminations > 0
    finally:
        vec.close()


def test_graph_env_passes_the_sb3_env_checker(ros_env, ros_namespace):
    env = LockstepHoverEnv(TASK, reward=REWARD, mode='composed', namespace=ros_namespace)
    try:
        check_env(env, warn=True)
    finally:
        env.close()


@pytest.mark.parametrize('disturbance', [None, {'models': ['gaussian']}])
def test_the_nodes_wait_at_each_reset_for_every_listener_the_env_graph_has(
        ros_env, ros_namespace, disturbance):
    """The simulator's odom_subscribers and the reward node's reward_subscribers, set by the
    env, are the subscriptions its graph really has (the learner, the reward and disturbance
    nodes): each episode's first state and reward, published once, must reach all of them."""
    env = LockstepHoverEnv(TASK, reward=REWARD, mode='composed', namespace=ros_namespace,
                           disturbance=disturbance)
    try:
        peers = {node.get_name(): node for node in env.peers._nodes}
        listeners = {}
        for name, topic in (('simulator', 'odom'), ('reward', 'reward')):
            pub = next(p for p in peers[name].publishers if p.topic_name.endswith(f'/{topic}'))
            deadline = time.monotonic() + 5.0
            while (pub.get_subscription_count() != peers[name].count_subscribers(pub.topic_name)
                   and time.monotonic() < deadline):
                time.sleep(0.01)
            listeners[name] = pub.get_subscription_count()
        assert listeners == {'simulator': peers['simulator'].node_cfg.odom_subscribers,
                             'reward': peers['reward'].node_cfg.reward_subscribers}
        assert listeners['simulator'] == (3 if disturbance else 2)
    finally:
        env.close()


def test_missing_peers_are_named_after_the_timeout(ros_env, ros_namespace):
    with pytest.raises(TimeoutError, match='missing simulator odom publisher.*reward/reset'):
        LockstepHoverEnv(TASK, mode='external', namespace=ros_namespace, peer_timeout_s=0.5)


def test_two_envs_make_one_clock_that_a_use_sim_time_node_sees_only_move_forward(
        ros_env, rclpy_context):
    import threading

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from quad_rl.ros.lockstep_env import graph_vec_env
    from quad_rl.ros.protocol import LOOP_QOS, stamp_ns
    from quad_rl.learning.train_config import TrainConfig

    observer = Node('clock_observer', context=rclpy_context,
                    parameter_overrides=[Parameter('use_sim_time', value=True)])
    seen = []  # (the /clock message, the observer's clock then), ns

    def on_clock(msg):
        seen.append((stamp_ns(msg.clock), observer.get_clock().now().nanoseconds))
    observer.create_subscription(Clock, '/clock', on_clock, LOOP_QOS)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(observer)
    spinning = threading.Thread(target=executor.spin, daemon=True)
    spinning.start()
    vec = graph_vec_env(TrainConfig(graph='composed', n_envs=2, task={'episode_s': 1.0}))
    try:
        vec.reset()
        for _ in range(3):  # the second simulator's time runs 3 control periods ahead
            vec.envs[1].reset()
        # What /clock sent before the observer had discovered it is lost: count from its first.
        for _ in range(100):
            if seen:
                break
            vec.step(np.zeros((2, 4)))
        first = len(seen)
        assert first, 'the observer got no /clock message in 100 steps'
        for _ in range(40):
            vec.step(np.zeros((2, 4)))
        wait_for(lambda: len(seen) >= first + 40, 5, 'a /clock message for each of 40 steps',
                 lambda: f'{len(seen) - first}')
        publishers = observer.count_publishers('/clock')
    finally:
        vec.close()
        executor.shutdown()
        spinning.join(timeout=5)
        observer.destroy_node()
    stamps, now = np.array(seen).T if seen else ([], [])
    assert publishers == 1
    assert np.all(np.diff(stamps) > 0), 'sim time on /clock went back'
    assert np.all(np.diff(now) >= 0) and now[-1] > 0, "the observer's clock went back"
