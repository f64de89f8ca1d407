"""Training PPO, SAC and A2C over the ROS graph: end to end, checkpoint, resume."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import signal
import subprocess
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from process_tree import alive, descendants, environ, script_name, start_training
from waits import wait_for
from quad_rl.learning.evaluation import fly_and_score, in_process_env
from quad_rl.paths import share_dir
from quad_rl.ros.graph import node_executable
from quad_rl.ros.lockstep_env import graph_vec_env
from quad_rl.learning.train_config import TrainConfig, load_train_config
import quad_rl.learning.training
from quad_rl.learning.training import train

SHORT = {'task': {'episode_s': 2.0}, 'eval_seeds': [10000, 10001],
         'checkpoint_every_steps': 256}


def config(**overrides) -> TrainConfig:
    values = dict(SHORT, **overrides)
    cfg = TrainConfig(**values)
    cfg.validate()
    return cfg


@pytest.mark.slow
@pytest.mark.parametrize('algo, hyper', [
    ('ppo', {'n_steps': 256, 'batch_size': 64}),
    ('a2c', {'n_steps': 16}),
    ('sac', {'learning_starts': 200, 'batch_size': 64, 'train_freq': 4, 'buffer_size': 2048}),
])
def test_each_algorithm_trains_over_the_graph_checkpoints_and_resumes(
        ros_env, tmp_path, algo, hyper):
    # 512 steps, then 512 more from the checkpoint: two PPO rollouts and 32 A2C updates a
    # side, and a SAC update every 4 steps after learning_starts (78 in the first).
    cfg = config(algo=algo, graph='composed', total_timesteps=512, hyperparameters=hyper)
    run = train(cfg, tmp_path, progress=False, vec_env_factory=graph_vec_env)
    assert (run / 'checkpoints' / 'latest.zip').exists() and (run / 'final.zip').exists()
    first = json.loads((run / 'eval.json').read_text())
    assert first['train_steps'] == cfg.total_timesteps
    more = config(algo=algo, graph='composed', total_timesteps=2 * cfg.total_timesteps,
                  hyperparameters=hyper)
    train(more, tmp_path, run_dir=run, progress=False, vec_env_factory=graph_vec_env)
    second = json.loads((run / 'eval.json').read_text())
    assert second['train_steps'] == 2 * cfg.total_timesteps
    assert len(second['episodes']) == 2 and (run / 'eval.png').stat().st_size > 0


@pytest.mark.slow
def test_training_in_process_and_over_the_graph_learn_the_same_policy(ros_env, tmp_path):
    # Same seed, same steps, two envs stepped together: the graph hands the learner exactly
    # what the in-process envs do, so PPO's updates, and the evaluation of what it learned,
    # agree to the bit.
    results = []
    for graph in ('in-process', 'composed'):
        cfg = config(graph=graph, total_timesteps=512, n_envs=2,
                     hyperparameters={'n_steps': 128, 'batch_size': 64})
        run = train(cfg, tmp_path / graph, progress=False,
                    vec_env_factory=None if graph == 'in-process' else graph_vec_env)
        results.append(json.loads((run / 'eval.json').read_text()))
    assert [e['distance_last_5s_m'] for e in results[0]['episodes']] == [
        e['distance_last_5s_m'] for e in results[1]['episodes']]


class Killed(Exception):
    """The run's process dying at once (kill -9): no checkpoint, nothing closed."""


def killed_after(steps: int, factory=None):
    """The envs of ``factory`` (default in process) whose run is killed at its ``steps``-th
    env step, taking the nodes it started with it."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class KilledAfter(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            self.left -= self.num_envs
            if self.left < 0:
                self.venv.close()
                raise Killed
            return self.venv.step_wait()

    def killed(cfg, log_dir):
        venv = KilledAfter((factory or quad_rl.learning.training.in_process_vec_env)(cfg, log_dir))
        venv.left = steps
        return venv
    return killed


def learned(run: Path, algo: str) -> dict:
    """What a run ends with: its final policy and optimizers, normalization, logs, evaluations
    (less the wall-clock columns)."""
    from quad_rl.learning.train_config import algorithm_class
    model = algorithm_class(algo).load(str(run / 'final.zip'), device='cpu')
    params = model.get_parameters()
    with open(run / 'final_vecnormalize.pkl', 'rb') as f:
        norm = pickle.load(f)
    evals = [r.split(',') for r in (run / 'evals.csv').read_text().splitlines()]
    return {'timesteps': model.num_timesteps, 'params': params,
            'normalization': [vars(norm.obs_rms), vars(norm.ret_rms)],
            'episodes': (run / 'episodes.csv').read_text(),
            'evals': [r[:1] + r[2:] for r in evals],
            'eval': [e['distance_last_5s_m']
                     for e in json.loads((run / 'eval.json').read_text())['episodes']]}


def same(a, b) -> bool:
    """Exact equality through dicts, lists, tensors and arrays."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    return bool(np.array_equal(a, b))


RESUMED = {'ppo': {'n_steps': 64, 'batch_size': 32, 'n_epochs': 2},
           'sac': {'learning_starts': 100, 'batch_size': 32, 'buffer_size': 2000}}


def killed_and_resumed(tmp_path, algo: str, factory=None, reward=None):
    """A run of 512 steps (2 envs) trained whole in process, and the same run killed at step
    320 and resumed (over ``factory``'s envs): both run folders."""
    cfg = config(algo=algo, graph='in-process', total_timesteps=512, n_envs=2,
                 eval_every_steps=256, eval_seeds=[10000], hyperparameters=RESUMED[algo],
                 reward=reward or {'mode': 'env'})
    whole = train(cfg, tmp_path, run_dir=tmp_path / 'whole', progress=False)
    if factory is not None:
        cfg = dataclasses.replace(cfg, graph='composed')
    cut = tmp_path / 'cut'
    with pytest.raises(Killed):
        train(cfg, tmp_path, run_dir=cut, progress=False,
              vec_env_factory=killed_after(320, factory))
    with open(cut / 'checkpoints' / 'latest_resume.pkl', 'rb') as f:
        state = pickle.load(f)
    assert state['timesteps'] == 256 and any(len(e['actions']) for e in state['episodes'])
    assert (cut / 'checkpoints' / 'latest_replay_buffer.pkl').exists() == (algo == 'sac')
    train(cfg, tmp_path, run_dir=cut, progress=False, vec_env_factory=factory)
    return whole, cut


@pytest.mark.parametrize('algo, reward', [('ppo', 'learned'), ('sac', 'env')])
def test_a_run_killed_and_resumed_ends_as_the_run_never_stopped(tmp_path, algo, reward):
    # A checkpoint at the rollout boundary at 256, killed at step 320: resumed from 256 with
    # the run's episodes in flight replayed (with the learned reward's attention as it was at
    # their start), its generators, normalization sums, episode log and (SAC) replay buffer,
    # it ends with the same policy, logs and evaluations to the bit.
    whole, cut = killed_and_resumed(tmp_path, algo, reward={'mode': reward})
    a, b = learned(whole, algo), learned(cut, algo)
    assert a['timesteps'] == 512 and len(a['evals']) == 3
    for part in a:
        assert same(a[part], b[part]), part


@pytest.mark.slow
@pytest.mark.parametrize('algo', ['ppo', 'sac'])
def test_a_run_killed_and_resumed_over_the_graph_ends_as_before(ros_env, tmp_path, algo):
    # The same over the composed graph: the episodes in flight are replayed over topics by
    # fresh simulator and reward nodes; the whole run is the in-process one (parity).
    whole, cut = killed_and_resumed(tmp_path, algo, graph_vec_env)
    a, b = learned(whole, algo), learned(cut, algo)
    for part in a:
        assert same(a[part], b[part]), part


def test_resume_takes_the_runs_own_config_and_records_what_changed(tmp_path, capsys):
    # The run's config.yaml, not the default recipe; --steps may change (recorded), a flag
    # that would make it another run is one line, exit 2, nothing written.
    from quad_rl.cli import main
    recipe = tmp_path / 'recipe.yaml'
    recipe.write_text(yaml.safe_dump(dict(SHORT, graph='in-process', n_envs=2,
                                          total_timesteps=256, eval_seeds=[10000],
                                          hyperparameters={'n_steps': 64, 'batch_size': 64})))
    handlers = [(s, signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM)]
    try:
        assert main(['train', '--config', str(recipe), '--out', str(tmp_path / 'runs')]) == 0
        run = next((tmp_path / 'runs').iterdir())
        capsys.readouterr()
        for flags, named in ((['--n-envs', '4'], 'n_envs=4'), (['--algo', 'sac'], "algo='sac'"),
                             (['--config', str(recipe)], '--config')):
            assert main(['train', '--resume', str(run), *flags]) == 2
            err = capsys.readouterr().err.splitlines()
            assert len(err) == 1 and named in err[0] and 'resume' in err[0], err
        assert not (run / 'resumes.yaml').exists()
        assert main(['train', '--resume', str(run), '--steps', '512', '--n-envs', '2']) == 0
    finally:
        for sig, handler in handlers:
            signal.signal(sig, handler)
    stored = load_train_config(run / 'config.yaml')
    assert (stored.graph, stored.n_envs, stored.total_timesteps) == ('in-process', 2, 512)
    changes = yaml.safe_load((run / 'resumes.yaml').read_text())
    assert [c['changes'] for c in changes] == [{'total_timesteps': [256, 512]}]
    assert json.loads((run / 'eval.json').read_text())['train_steps'] == 512


def test_a_run_with_init_from_starts_from_that_runs_policy_and_statistics(tmp_path, capsys):
    """init_from: the new run (learning rate 0, so nothing it does moves the weights) ends with
    the other run's final policy, and its observation statistics go on from that run's; a run
    that does not fit is one line, exit 2, and no run folder."""
    from quad_rl.cli import main
    from quad_rl.learning.train_config import algorithm_class
    recipe = dict(SHORT, graph='in-process', n_envs=1, eval_seeds=[10000],
                  hyperparameters={'n_steps': 64, 'batch_size': 64})
    first, second = tmp_path / 'first.yaml', tmp_path / 'second.yaml'
    first.write_text(yaml.safe_dump(dict(recipe, total_timesteps=256)))
    handlers = [(s, signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM)]
    try:
        assert main(['train', '--config', str(first), '--out', str(tmp_path / 'a')]) == 0
        source = next((tmp_path / 'a').iterdir())
        capsys.readouterr()
        for change, named in (
                ({}, None), ({'algo': 'a2c'}, "same algo as this one, 'a2c' (it has 'ppo')"),
                ({'task': {'episode_s': 2.0, 'error_integral_clip_m_s': 1.0}},
                 'observation size as this one, 75 (it has 72)'),
                ({'init_from': str(tmp_path / 'none')}, 'a finished run folder')):
            data = dict(recipe, total_timesteps=64, init_from=str(source),
                        hyperparameters={'n_steps': 64, 'batch_size': 64, 'learning_rate': 0.0})
            data.update(change)
            if data.get('algo') == 'a2c':
                data['hyperparameters'] = {}
            # The run that works is given its source by the flag, the others by the YAML.
            flag = ['--init-from', data.pop('init_from')] if named is None else []
            second.write_text(yaml.safe_dump(data))
            out = tmp_path / ('b' if named is None else 'refused')
            status = main(['train', '--config', str(second), '--out', str(out), *flag])
            if named is None:
                capsys.readouterr()
            else:
                err = capsys.readouterr().err.splitlines()
                assert status == 2 and len(err) == 1 and 'init_from=' in err[0], err
                assert named in err[0] and not out.exists(), err
    finally:
        for sig, handler in handlers:
            signal.signal(sig, handler)
    assert status == 2 and not (tmp_path / 'refused').exists()
    run = next((tmp_path / 'b').iterdir())
    weights = [algorithm_class('ppo').load(str(r / 'final.zip'), device='cpu').policy.state_dict()
               for r in (source, run)]
    assert same(weights[0], weights[1])
    counts = [pickle.loads((r / 'final_vecnormalize.pkl').read_bytes()).obs_rms.count
              for r in (source, run)]
    assert counts[1] > counts[0] + 60  # the 64 steps of the second run on top


@pytest.mark.slow
def test_ppo_in_process_learns_to_beat_the_hover_rpm_in_25k_steps(tmp_path):
    # The shipped recipe (config/train_hover.yaml) with updates 8x as frequent, smaller and
    # faster. It hovers only after a phase of drifting away: at 20 k steps half the seeds are
    # still worse than the zero action. Seed 0 ends 0.10 m off against 0.37 m for the zero
    # action (seeds 1-3: 0.08, 0.09, 0.29 m); 31 s of CPU, 48 s on 2 busy cores. On another
    # CPU (an AMD EPYC) the math differs in the last bit, the run with it, and seed 0 ends
    # 0.21 m off: the bound is 70 % of the zero action's distance, a clear win either way.
    cfg = load_train_config(share_dir() / 'config' / 'train_hover.yaml', {
        'graph': 'in-process', 'total_timesteps': 25_000, 'seed': 0,
        'eval_seeds': list(range(10000, 10010))})
    cfg.hyperparameters.update(n_steps=256, batch_size=64, learning_rate=1e-3)
    cfg.validate()
    trained = json.loads((train(cfg, tmp_path, progress=False) / 'eval.json').read_text())
    env = in_process_env(cfg)
    try:
        hover = fly_and_score(env, lambda obs: np.zeros(4), cfg.eval_seeds)
    finally:
        env.close()
    assert hover['crashes'] == 0 and trained['crashes'] == 0
    assert trained['mean_distance_last_5s_m'] < 0.7 * hover['mean_distance_last_5s_m']


def test_the_shipped_configs_load_and_bad_values_are_one_line_errors(tmp_path):
    recipes = sorted((share_dir() / 'config').glob('train_*.yaml'))
    assert [p.stem for p in recipes] == ['train_a2c', 'train_hover', 'train_robust',
                                         'train_robust_randomized', 'train_sac']
    for path in recipes:
        assert load_train_config(path).algo in ('ppo', 'sac', 'a2c')
    bad = tmp_path / 'bad.yaml'
    for text, name in (('algo: dqn', 'algo'), ('total_timesteps: -5', 'total_timesteps'),
                       ('task: {episode_s: 0}', 'episode_s'), ('lr: 1', 'lr')):
        bad.write_text(text)
        with pytest.raises(ValueError) as err:
            load_train_config(bad)
        assert name in str(err.value) and '\n' not in str(err.value)


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_interrupting_training_leaves_a_checkpoint_and_no_orphans(ros_env, tmp_path, sig):
    from stable_baselines3 import PPO
    cmd = [str(node_executable('quad-rl')), 'train', '--graph', 'processes', '--n-envs', '2',
           '--steps', '100000', '--out', str(tmp_path)]
    # A mark every process of this run inherits, to find any left over (reparented ones
    # included); no discovery range, so quad-rl must choose LOCALHOST for its nodes itself.
    mark = uuid.uuid4().hex
    env = dict(ros_env, QUAD_RL_TEST_RUN=mark)
    env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE')
    proc = start_training(cmd, env, tmp_path)
    try:
        children = {pid: script_name(pid) for pid in descendants(proc.pid)}
        assert sorted(children.values()) == ['recorder', 'reward', 'reward', 'simulator',
                                             'simulator'], children
        for pid in children:
            started = environ(pid)
            assert started['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
            assert started['ROS_DOMAIN_ID'] == ros_env['ROS_DOMAIN_ID']
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    checkpoint = next(tmp_path.glob('*/checkpoints/latest.zip'))
    assert PPO.load(str(checkpoint), device='cpu').num_timesteps > 0
    assert not [pid for pid in children if alive(pid)]
    assert _marked(mark) == []  # no process of the run left anywhere
    # The recorder started with the run and was finalized on the way out.
    from quad_rl.bags.reader import Bag
    bag_dir = next(tmp_path.glob('*/bags/*'))
    assert (bag_dir / 'metadata.yaml').is_file()
    with Bag(bag_dir, repair=False) as bag:
        assert '/quad_0/odom' in bag.topics and bag.episodes()
        assert next(iter(bag.messages(['/quad_1/reward'])), None) is not None


# Imported by every Python process of a run through PYTHONPATH: holds one simulator inside
# its reset service callback, for a minute, once the test arms it: a kill lands there on
# purpose, and the node cannot act on the signal its launcher's death sends it until the
# callback returns (rclpy runs Python signal handlers between callbacks).
RESET_HOOK = """
import os, signal, sys, time
if sys.argv[0].endswith('/simulator') and os.environ.get('QUAD_RL_RESET_HOOK'):
    from quad_rl.ros.nodes import simulator
    original = simulator.SimulatorNode._on_reset

    def held(self, request, response):
        hook = os.environ['QUAD_RL_RESET_HOOK']
        try:
            os.rename(hook + '.armed', hook + '.in_reset')  # one simulator, once
        except FileNotFoundError:
            return original(self, request, response)
        # Stuck in C with the signals blocked: the launcher's death signal waits.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        time.sleep(60.0)
        return original(self, request, response)
    simulator.SimulatorNode._on_reset = held
"""


@pytest.mark.slow
def test_a_learner_killed_inside_a_reset_leaves_no_node_a_readable_bag_and_resumes(
        ros_env, tmp_path):
    from stable_baselines3 import PPO
    from quad_rl.bags.reader import Bag
    hook_dir = tmp_path / 'hook'
    hook_dir.mkdir()
    (hook_dir / 'sitecustomize.py').write_text(RESET_HOOK)
    hook = tmp_path / 'reset'
    config = tmp_path / 'train.yaml'
    config.write_text('algo: ppo\nnormalize: false\ncheckpoint_every_steps: 256\n'
                      'task: {episode_s: 1.0}\neval_seeds: [10000]\n'
                      'hyperparameters: {n_steps: 128, batch_size: 64}\n')
    mark = uuid.uuid4().hex
    env = dict(ros_env, QUAD_RL_TEST_RUN=mark, QUAD_RL_RESET_HOOK=str(hook),
               PYTHONPATH=os.pathsep.join([str(hook_dir)] + [p for p in [
                   ros_env.get('PYTHONPATH')] if p]))
    cmd = [str(node_executable('quad-rl')), 'train', '--config', str(config), '--graph',
           'processes', '--n-envs', '2', '--steps', '100000', '--out', str(tmp_path)]
    proc = start_training(cmd, env, tmp_path)
    try:
        run = next(tmp_path.glob('hover__*'))
        wait_for(lambda: (run / 'checkpoints' / 'latest.zip').exists(), 120, 'a checkpoint')
        hook.with_suffix('.armed').touch()
        wait_for(lambda: hook.with_suffix('.in_reset').exists() or proc.poll() is not None, 60,
                 'a simulator inside its reset')
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        proc.communicate(timeout=10)
        wait_for(lambda: not _marked(mark), 15, 'every node of the killed learner exits',
                 lambda: [script_name(p) for p in _marked(mark)])
        gone_s = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    print(f'\nkilled inside a reset: every node gone {gone_s:.1f} s later')
    with Bag(next(run.glob('bags/*'))) as bag:
        assert '/quad_0/odom' in bag.topics and len(bag.episodes()) >= 2
    saved = PPO.load(str(run / 'checkpoints' / 'latest.zip'), device='cpu').num_timesteps
    resumed = subprocess.run([str(node_executable('quad-rl')), 'train', '--resume', str(run),
                              '--steps', str(saved + 256)], env=dict(ros_env),
                             capture_output=True, text=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr
    assert PPO.load(str(run / 'checkpoints' / 'latest.zip'),
                    device='cpu').num_timesteps == saved + 256
    # The resumed run records a bag of its own beside the first.
    assert sorted(p.name for p in (run / 'bags').iterdir()) == [run.name, f'{run.name}_1']


def _marked(mark: str) -> list[int]:
    """Live processes whose environment carries QUAD_RL_TEST_RUN=mark."""
    found = []
    for path in Path('/proc').glob('[0-9]*'):
        try:
            if (environ(int(path.name)).get('QUAD_RL_TEST_RUN') == mark
                    and alive(int(path.name))):
                found.append(int(path.name))
        except (OSError, ValueError):
            continue
    return found


@pytest.mark.slow
def test_controller_node_flies_a_trained_policy_like_the_in_process_twin(ros_env, tmp_path,
                                                                         ros_namespace):
    from quad_rl.config import episode_seed
    from quad_rl.sim.flight import fly
    from quad_rl.ros.graph import fly_over_topics
    from quad_rl.sim.physics import QuadrotorSim, SimConfig
    from quad_rl.control.pilot import PolicyPilot
    cfg = config(graph='in-process', total_timesteps=512,
                 hyperparameters={'n_steps': 256, 'batch_size': 64})
    run = train(cfg, tmp_path, progress=False)
    sim_params = {'initial_position_m': [0.0, 0.0, 1.0], 'initial_position_noise_m': 0.2}
    traj, _ = fly_over_topics(sim_params, {'policy_run': str(run), 'episode_steps': 30},
                              namespace=ros_namespace, log_dir=tmp_path / 'logs')
    twin = fly(QuadrotorSim(SimConfig(**sim_params)), PolicyPilot(run), 30,
               seed=episode_seed(0, 0))
    assert np.max(np.abs(traj[:, 1:] - twin)) <= 1e-9


@pytest.mark.slow
def test_the_learner_executable_names_the_missing_peers(ros_env, tmp_path):
    proc = subprocess.run([str(node_executable('learner')), '--n-envs', '1', '--steps', '64',
                           '--no-record', '--out', str(tmp_path), '--ros-args', '-p',
                           'seed:=3', '-p', 'peer_timeout_s:=2.0'],
                          env=ros_env, capture_output=True, text=True, timeout=60)
    errors = [line for line in proc.stderr.splitlines() if 'error' in line]
    assert proc.returncode == 2
    assert len(errors) == 1 and 'missing simulator odom publisher' in errors[0], proc.stderr
    assert 'after 2.0 s' in errors[0], errors[0]  # the wait the user asked for
    assert not list(tmp_path.iterdir())  # no run folder of a run that never started


@pytest.mark.slow
def test_the_learner_joins_nodes_started_by_hand_in_the_environments_domain(ros_env, tmp_path):
    # As a user would: ROS_DOMAIN_ID set in the shell, simulator and reward started by hand in
    # /quad_0, then the learner, which must not choose a domain of its own.
    from quad_rl.processes import node_processes
    from quad_rl.ros.graph import params_args
    reward = {'mode': 'env', 'k_exponent': 0.5}
    (tmp_path / 'train.yaml').write_text(yaml.safe_dump({
        'algo': 'ppo', 'n_envs': 1, 'total_timesteps': 64, 'normalize': False,
        'hyperparameters': {'n_steps': 64, 'batch_size': 32}, 'reward': reward,
        'task': {'episode_s': 1.0}, 'eval_seeds': [10000], 'sim': {}}))
    nodes = [[str(node_executable(name))] + params_args(overrides=params, namespace='/quad_0')
             for name, params in (('simulator', {}), ('reward', reward))]
    with node_processes(nodes, {}, tmp_path / 'logs'):
        proc = subprocess.run([str(node_executable('learner')), '--config',
                               str(tmp_path / 'train.yaml'), '--out', str(tmp_path / 'runs'),
                               '--no-record'], env=ros_env, capture_output=True, text=True,
                              timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    first = proc.stdout.splitlines()[0]
    assert first.startswith(f'quad-rl train: ROS 2 domain {ros_env["ROS_DOMAIN_ID"]} (from '
                            'ROS_DOMAIN_ID), rmw_fastrtps_cpp'), proc.stdout
    assert '64 steps in' in proc.stdout


def test_evaluations_during_training_are_logged_and_stop_it_once_it_hovers(tmp_path):
    # Every 256 steps the policy flies the held-out starts in process; a bound no policy can
    # miss (100 m, and episodes too short to crash) stops training at the first of them.
    cfg = config(graph='in-process', total_timesteps=2048, eval_every_steps=256,
                 stop_distance_m=100.0, task={'episode_s': 0.5},
                 hyperparameters={'n_steps': 128, 'batch_size': 64})
    run = train(cfg, tmp_path, progress=False)
    rows = (run / 'evals.csv').read_text().splitlines()
    assert rows[0].split(',') == ['timesteps', 'train_wall_s', 'mean_distance_last_5s_m',
                                  'crashes', 'mean_rotor_rpm']
    assert len(rows) == 2 and int(rows[1].split(',')[0]) == 256
    assert json.loads((run / 'eval.json').read_text())['train_steps'] == 256
    # Without the bound it trains its budget and evaluates every 256 steps.
    longer = train(dataclasses.replace(cfg, stop_distance_m=0.0), tmp_path / 'b',
                   progress=False)
    steps = [int(r.split(',')[0]) for r in (longer / 'evals.csv').read_text().splitlines()[1:]]
    assert steps == list(range(256, 2049, 256))
    assert json.loads((longer / 'eval.json').read_text())['train_steps'] == 2048


def test_evaluations_and_episodes_reach_tensorboard_and_the_best_policy_is_kept(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from quad_rl.learning.evaluation import evaluate
    # Rollouts of 96 steps: the evaluations at 256, 512, 768 fall inside them.
    cfg = config(graph='in-process', total_timesteps=768, eval_every_steps=256,
                 eval_seeds=[10000, 10001], reward={'mode': 'frozen'},
                 hyperparameters={'n_steps': 96, 'batch_size': 32})
    run = train(cfg, tmp_path, progress=False)
    tb = EventAccumulator(str(next((run / 'tb').iterdir()))).Reload()
    scalars = {tag: [(e.step, e.value) for e in tb.Scalars(tag)] for tag in tb.Tags()['scalars']}
    evals = quad_rl.learning.training.read_episode_log(run / 'evals.csv')
    assert [s for s, _ in scalars['eval/mean_distance_last_5s_m']] == [256, 512, 768]
    assert np.allclose([v for _, v in scalars['eval/mean_distance_last_5s_m']],
                       evals['mean_distance_last_5s_m'], rtol=1e-5)
    assert np.allclose([v for _, v in scalars['eval/crash_rate']], evals['crashes'] / 2)
    assert np.allclose([v for _, v in scalars['eval/mean_rotor_rpm']], evals['mean_rotor_rpm'],
                       rtol=1e-5)
    episodes = quad_rl.learning.training.read_episode_log(run / 'episodes.csv')
    for column in ('length', 'final_distance_m'):
        values = [v for _, v in scalars[f'episode/{column}']]
        assert values and min(episodes[column]) - 1e-6 <= min(values)
        assert max(values) <= max(episodes[column]) + 1e-6
    weights = np.array([[v for _, v in scalars[f'reward/weight_{i}']] for i in range(5)])
    assert np.allclose(weights.sum(axis=0), 1.0) and weights.std(axis=0).max() > 0.0
    entropy = np.array([v for _, v in scalars['reward/weight_entropy']])
    assert np.all((entropy > 0.0) & (entropy < np.log(5)))
    # frozen with Q tokens: the worst evaluator gets about the mean's 1/5 (quad-rl focus)
    worst = np.array([v for _, v in scalars['reward/weight_on_worst']])
    assert len(worst) == weights.shape[1] and np.all(np.abs(worst - 0.2) < 0.02)
    # best.zip is the policy of the best evaluation (fewest crashes, then distance; here the
    # second of three, not the final policy): saved at its step, flown again it scores it.
    from stable_baselines3 import PPO
    best = int(np.lexsort((evals['mean_distance_last_5s_m'], evals['crashes']))[0])
    assert best == 1
    assert PPO.load(str(run / 'best.zip'), device='cpu').num_timesteps == 512
    again = evaluate(run / 'best.zip', cfg, cfg.eval_seeds,
                     vecnorm_path=run / 'best_vecnormalize.pkl')
    assert again['mean_distance_last_5s_m'] == pytest.approx(
        evals['mean_distance_last_5s_m'][best], rel=1e-5)
    assert (run / 'evals.png').stat().st_size > 0


def test_every_evaluation_during_training_flies_the_held_out_episodes_of_evaluate(tmp_path):
    """Under a disturbance, whose gusts are seeded by the episode's number in its env: the
    second evaluation of an unchanged policy flies what the first did, and what evaluate()
    flies, so evaluations compare policies, not gusts (and a resumed run's match its twin's)."""
    from stable_baselines3 import PPO
    from quad_rl.learning.evaluation import evaluate
    cfg = config(graph='in-process', eval_every_steps=64, eval_seeds=[10000, 10001],
                 disturbance={'models': ['gaussian'], 'gaussian': {'sigma_n': [0.05] * 3}})
    model = PPO('MlpPolicy', in_process_env(cfg), seed=0, device='cpu')
    model.save(str(tmp_path / 'policy.zip'))
    evals = quad_rl.learning.training.PeriodicEvaluation(cfg, tmp_path / 'evals.csv', 0)
    first, second = (evals.run(model, None, steps, 0.0) for steps in (64, 128))
    again = evaluate(tmp_path / 'policy.zip', cfg, cfg.eval_seeds)
    distances = [[e['distance_m'] for e in r['episodes']] for r in (first, second, again)]
    assert distances[0] == distances[1] == distances[2]
    calm = evaluate(tmp_path / 'policy.zip', dataclasses.replace(cfg, disturbance={}),
                    cfg.eval_seeds)
    assert [e['distance_m'] for e in calm['episodes']] != distances[0]  # the gusts act
