"""Fleets over the graph: F fleets of K vehicles return, per vehicle, what F K in-process
envs return, step for step, across per-vehicle resets and with a disturbance."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.processes import NodeLost
from quad_rl.control.reward import RewardConfig
from quad_rl.ros.fleet_env import FleetLink, FleetVecEnv

REWARD = RewardConfig(mode='frozen')
# Short episodes that the actions end by tilting too far, and a force and a wind: per-vehicle
# auto-resets at different steps, the termination penalty and both channels cross the wire; the
# sine makes a force of the episode's time.
TASK = HoverTaskConfig(episode_s=0.5, termination_penalty=3.0)
DISTURBANCE = {'models': ['gaussian', 'arma_wind', 'sine'], 'gaussian': {'sigma_n': [0.02] * 3},
               'sine': {'period_s': 0.2}}


def fleets(mode, prefix, log_dir, fleets=2, size=3, disturbance=DISTURBANCE, step_timeout_s=5.0,
           **vec_kwargs):
    links = []
    try:
        for j in range(fleets):
            # Parity, not fault detection: node processes on a loaded 2-core machine may
            # answer a probe late, so the probes get more time than the default 1.5 s.
            links.append(FleetLink(j, size, TASK, SimConfig(), REWARD, mode, disturbance,
                                   step_timeout_s=step_timeout_s, log_dir=log_dir,
                                   prefix=prefix,
                                   publish_clock=j == 0))
    except BaseException:
        for link in links:
            link.close()
        raise
    return FleetVecEnv(links, TASK, SimConfig(), REWARD.mode, **vec_kwargs)


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['composed', 'processes'])
def test_two_fleets_of_three_match_six_in_process_envs(ros_env, ros_namespace, mode, tmp_path):
    vec = fleets(mode, ros_namespace, tmp_path)
    twin = DummyVecEnv([lambda: HoverEnv(TASK, reward=REWARD, disturbance=DISTURBANCE)
                        for _ in range(6)])
    calm = DummyVecEnv([lambda: HoverEnv(TASK, reward=REWARD) for _ in range(6)])
    try:
        for v in (vec, twin, calm):
            v.seed(7)
        obs, ref, _ = vec.reset(), twin.reset(), calm.reset()
        assert np.array_equal(obs, ref) and len({o.tobytes() for o in obs}) == 6
        ends, terminations, moved = np.zeros(6, int), 0, 0.0
        for k in range(60):
            actions = 0.3 * np.sin(0.2 * k + np.arange(24).reshape(6, 4))
            obs, rewards, dones, infos = vec.step(actions)
            ref, ref_rewards, ref_dones, ref_infos = twin.step(actions)
            moved = max(moved, float(np.abs(ref - calm.step(actions)[0]).max()))
            assert np.array_equal(obs, ref) and np.array_equal(rewards, ref_rewards)
            assert np.array_equal(dones, ref_dones)
            for info, ref_info in zip(infos, ref_infos):
                assert info['env_reward'] == ref_info['env_reward']
                assert np.array_equal(info['reward_weights'], ref_info['reward_weights'])
                assert info['TimeLimit.truncated'] == ref_info['TimeLimit.truncated']
                assert ('terminal_observation' in info) == ('terminal_observation' in ref_info)
                if 'terminal_observation' in ref_info:
                    assert np.array_equal(info['terminal_observation'],
                                          ref_info['terminal_observation'])
            ends += dones
            terminations += sum(d and not i['TimeLimit.truncated'] for d, i in zip(dones, infos))
        # Every vehicle ended three episodes or more, some by leaving the envelope, and the
        # disturbance moved them.
        assert np.all(ends >= 3) and terminations > 0 and moved > 1e-4
    finally:
        vec.close()


@pytest.mark.slow
def test_a_fleet_start_whose_reward_was_missed_is_reset_again_to_the_same_starts(
        ros_env, ros_namespace, tmp_path):
    # The fleet's form of the lockstep env's missed start (test_lockstep_env): the reward of
    # the fleet's first state is lost, as to a reward node that has not yet matched a
    # (re)joined simulator; the reset is made again and the vehicles fly as in process.
    from test_lockstep_env import MissTheNextStart
    vec = fleets('composed', ros_namespace, tmp_path, fleets=1, size=2, disturbance=None,
                 step_timeout_s=1.5)  # the missed reward is awaited max(5 s, 3 x this)
    twin = DummyVecEnv([lambda: HoverEnv(TASK, reward=REWARD) for _ in range(2)])
    try:
        for v in (vec, twin):
            v.seed(5)
        link = vec.links[0]
        link._rewards = MissTheNextStart()
        link._rewards.armed = True
        assert np.array_equal(vec.reset(), twin.reset())
        assert not link._rewards.armed  # the first start's reward was lost
        for k in range(20):  # past the 15-step episodes' ends and resets
            obs, rewards, dones, _ = vec.step(hover_actions(2, k))
            ref, ref_rewards, ref_dones, _ = twin.step(hover_actions(2, k))
            assert np.array_equal(obs, ref) and np.array_equal(rewards, ref_rewards)
            assert np.array_equal(dones, ref_dones)
    finally:
        vec.close()


def hover_actions(n: int, k: int) -> np.ndarray:
    """Small actions that keep every vehicle flying for a while."""
    return 0.05 * np.sin(0.3 * k + np.arange(4 * n).reshape(n, 4))


@pytest.mark.slow
def test_a_killed_fleet_simulator_is_named_within_2s_and_stops_the_run(
        ros_env, ros_namespace, tmp_path):
    vec = fleets('processes', ros_namespace, tmp_path, disturbance=None, step_timeout_s=1.5)
    try:
        vec.seed(4)
        vec.reset()
        for k in range(5):
            vec.step(hover_actions(6, k))
        os.kill(vec.links[1].peers.processes['simulator'].pid, signal.SIGKILL)
        killed = time.monotonic()
        with pytest.raises(NodeLost) as err:
            for k in range(30):
                vec.step(hover_actions(6, k))
        detected_s = time.monotonic() - killed
    finally:
        vec.close()
    print(f'\nfleet simulator 2 of 2 (stop): killed -> named in {detected_s:.3f} s')
    assert err.value.nodes == [f'{ros_namespace}/fleet_1/simulator']
    assert detected_s < 2.0


@pytest.mark.slow
def test_with_restart_the_killed_fleet_is_restarted_and_only_its_episodes_are_cut_short(
        ros_env, ros_namespace, tmp_path, capfd):
    vec = fleets('processes', ros_namespace, tmp_path, disturbance=None, step_timeout_s=1.5,
                 on_node_loss='restart', node_wait_s=30.0)
    try:
        vec.seed(4)
        vec.reset()
        for k in range(5):
            vec.step(hover_actions(6, k))
        old = vec.links[1].peers.processes['simulator']
        capfd.readouterr()
        os.kill(old.pid, signal.SIGKILL)
        killed = time.time()
        for k in range(30):
            obs, _, dones, infos = vec.step(hover_actions(6, k))
            if dones.any():
                break
        # When the learner's log named it: "[ERROR] [<epoch s>] [...]: ... went quiet ...".
        line = next(line for line in capfd.readouterr().err.splitlines()
                    if 'fleet_1/simulator went quiet' in line)
        detected_s = float(line.split('[')[2].split(']')[0]) - killed
        # Fleet 1's three episodes were cut short, fleet 0's go on; then all six keep stepping.
        assert dones.tolist() == [False] * 3 + [True] * 3
        assert all(infos[i]['cut_short'] == f'{ros_namespace}/fleet_1/simulator'
                   for i in range(3, 6))
        assert all('cut_short' not in infos[i] for i in range(3))
        new = vec.links[1].peers.processes['simulator']
        assert new.pid != old.pid and new.poll() is None
        for k in range(20):
            obs, _, dones, infos = vec.step(hover_actions(6, k))
            assert not any('cut_short' in info for info in infos)
    finally:
        vec.close()
    print(f'\nfleet simulator 2 of 2 (restart): killed -> named in {detected_s:.3f} s')
    assert detected_s < 2.0


@pytest.mark.slow
def test_ppo_over_two_fleets_of_two_learns_what_four_in_process_envs_learn(ros_env, tmp_path):
    import json

    from stable_baselines3 import PPO

    from quad_rl.ros.lockstep_env import graph_vec_env
    from quad_rl.learning.train_config import TrainConfig
    from quad_rl.learning.training import train
    runs = {}
    for graph, fleet in (('in-process', 0), ('composed', 2)):
        cfg = TrainConfig(graph=graph, fleet_size=fleet, n_envs=4, total_timesteps=1024,
                          task={'episode_s': 2.0}, eval_seeds=[10000, 10001],
                          checkpoint_every_steps=1024,
                          hyperparameters={'n_steps': 128, 'batch_size': 64})
        cfg.validate()
        runs[graph] = train(cfg, tmp_path / graph, progress=False,
                            vec_env_factory=None if graph == 'in-process' else graph_vec_env)
    evals = [json.loads((run / 'eval.json').read_text())['episodes'] for run in runs.values()]
    assert [e['distance_last_5s_m'] for e in evals[0]] == [e['distance_last_5s_m']
                                                           for e in evals[1]]
    params = [PPO.load(str(run / 'final.zip'), device='cpu').policy.state_dict()
              for run in runs.values()]
    assert all((params[0][k] == params[1][k]).all() for k in params[0])


@pytest.mark.slow
def test_a_fleet_run_records_a_bag_that_decodes_whole_with_every_vehicles_episodes(
        ros_env, tmp_path):
    import csv
    import subprocess
    from collections import Counter

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from quad_rl.bags.reader import Bag
    from quad_rl.ros.graph import node_executable
    config = tmp_path / 'train.yaml'
    # Episodes of at most 15 steps: every vehicle ends several, at steps of its own.
    config.write_text('algo: ppo\nnormalize: false\ncheckpoint_every_steps: 512\n'
                      'task: {episode_s: 0.5}\neval_seeds: [10000]\n'
                      'hyperparameters: {n_steps: 64, batch_size: 64}\n')
    quad_rl = str(node_executable('quad-rl'))
    proc = subprocess.run([quad_rl, 'train', '--config', str(config), '--graph', 'processes',
                           '--n-envs', '4', '--fleet-size', '2', '--steps', '512', '--out',
                           str(tmp_path)], env=ros_env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert 'layout: processes, 4 env(s) in 2 fleet(s) of 2; CPU ' in proc.stdout
    run = next(tmp_path.glob('hover__*'))
    bag = run / 'bags' / run.name
    # mcap's own ROS 2 decoder, from the schemas in the bag, decodes every message; the
    # states it reads list each vehicle as often as the index counts its states.
    states, topics = Counter(), Counter()
    for path in sorted(bag.glob('*.mcap')):
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages():
                topics[channel.topic] += 1
                if channel.topic.endswith('/fleet/state'):
                    states.update(name.split('/')[0] for name in msg.joint_names)
    assert {t for t in topics} == {f'/fleet_{j}/fleet/{rel}' for j in range(2) for rel in (
        'state', 'rotor_cmd', 'reward', 'reward/description', 'episode')}
    with Bag(bag) as b:
        episodes = b.episodes()
        assert b.missed() == {}
    vehicles = sorted({e['namespace'] for e in episodes})
    assert vehicles == [f'/quad_{i}' for i in range(4)]
    for v in vehicles:
        mine = [e for e in episodes if e['namespace'] == v]
        assert [e['episode'] for e in mine] == list(range(len(mine))) and len(mine) >= 4
        assert sum(e['states'] for e in mine) == states[v.strip('/')]
        # Each episode is its reset state and its steps: 512 steps over 4 vehicles.
        assert sum(e['states'] - 1 for e in mine) == 128
        assert {e['outcome'] for e in mine} == {'ended'}
        assert len({e['start_ns'] for e in mine}) == len(mine)
    # The report: a row per vehicle and episode, with its distance and its return.
    out = tmp_path / 'report'
    proc = subprocess.run([quad_rl, 'report', str(bag), '--out', str(out)], env=ros_env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    with open(out / 'summary.csv') as f:
        rows = [r for r in csv.DictReader(f) if r['episode'] != 'overall']
    assert [(r['namespace'], int(r['episode'])) for r in rows] == [
        (e['namespace'], e['episode']) for e in episodes]
    assert all(float(r['distance_start_m']) > 0 and np.isfinite(float(r['return']))
               and float(r['rotor_speed_mean_rad_s']) > 0 for r in rows)


def test_a_benchmark_case_reads_from_its_text_and_a_bad_one_is_named():
    from quad_rl.ros.training_bench import parse_case
    assert parse_case('processes:4:4') == ('processes', 'processes', 4, 4)
    assert parse_case('subprocess:2') == ('in process, SubprocVecEnv', 'subprocess', 2, 0)
    for bad in ('processes', 'processes:x', 'proc:4', 'in-process:4:2', 'processes:4:3',
                'processes:4:4:1', 'composed:0'):
        with pytest.raises(ValueError, match=f"case '{bad}' is invalid: expected KIND"):
            parse_case(bad)
