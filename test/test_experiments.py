"""Experiments: the grid and its configs, the statistics, resuming after an interruption, and
every shipped study end to end at its tiny budget over the graph."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from quad_rl.config import ConfigError, merge
from quad_rl.experiments.plan import load_experiment, plan
from quad_rl.experiments.results import mean_ci
from quad_rl.training import EpisodeLog, read_episode_log
from waits import wait_for

CONFIGS = sorted(p.stem for p in (Path(__file__).parent.parent / 'config' / 'experiments')
                 .glob('*.yaml'))


def test_the_shipped_studies_are_the_papers():
    assert CONFIGS == ['fig13_wind', 'fig4_single_pid', 'fig5_6_learning_rates',
                       'fig7_12_disturbances']


@pytest.mark.parametrize('name, runs, algos', [
    ('fig4_single_pid', 6 * 5, {'ppo'}),
    ('fig5_6_learning_rates', 2 * 3 * 5, {'ppo'}),
    ('fig7_12_disturbances', 3 * 4 * 5, {'a2c', 'sac', 'ppo'}),
    ('fig13_wind', 3 * 2 * 5, {'a2c', 'sac', 'ppo'}),
])
def test_each_grid_is_variants_times_seeds_with_its_overrides(name, runs, algos, tmp_path):
    exp = load_experiment(name)
    grid = plan(exp, 'reduced', tmp_path)
    assert len(grid) == runs
    assert {run.cfg.algo for run in grid} == algos
    assert len({run.directory for run in grid}) == runs
    assert {run.seed for run in grid} == set(range(5))
    assert all(run.cfg.total_timesteps == exp.budgets['reduced'].steps for run in grid)
    for run in grid:  # each level's overrides reached the run's config
        for level in run.variant:
            for key, value in level.train.items():
                have = getattr(run.cfg, key)
                assert (have == value if not isinstance(value, dict)
                        else {k: have[k] for k in value} == value), (run.directory, key)


def test_a_level_with_another_recipe_brings_its_hyperparameters(tmp_path):
    grid = plan(load_experiment('fig13_wind'), 'tiny', tmp_path)
    sac = next(run.cfg for run in grid if run.cfg.algo == 'sac')
    ppo = next(run.cfg for run in grid if run.cfg.algo == 'ppo')
    assert 'learning_starts' in sac.hyperparameters and 'n_steps' not in sac.hyperparameters
    assert ppo.hyperparameters['n_steps'] == 512
    assert sac.n_envs == 1  # the tiny budget's override wins over the recipe's 4


def test_merge_is_deep_and_leaves_its_inputs_alone():
    base = {'a': {'x': 1, 'y': [1]}, 'b': 2}
    out = merge(base, {'a': {'y': [2]}, 'c': 3})
    assert out == {'a': {'x': 1, 'y': [2]}, 'b': 2, 'c': 3}
    assert base == {'a': {'x': 1, 'y': [1]}, 'b': 2}


def test_mean_ci_is_the_student_t_interval():
    mean, half, n = mean_ci([1.0, 2.0, 4.0, float('nan')])
    sample = np.array([1.0, 2.0, 4.0])
    assert n == 3 and mean == pytest.approx(sample.mean())
    assert half == pytest.approx(stats.t.ppf(0.975, 2) * sample.std(ddof=1) / np.sqrt(3))
    # the interval covers the mean ~95 % of the time on normal samples
    rng = np.random.default_rng(0)
    covered = [abs(m) <= h for m, h, _ in (mean_ci(rng.normal(size=5)) for _ in range(2000))]
    assert 0.935 < np.mean(covered) < 0.965
    assert np.isnan(mean_ci([3.0])[1]) and mean_ci([])[2] == 0


def _write(tmp_path, data) -> Path:
    path = tmp_path / 'exp.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


GOOD = {'name': 'probe', 'axes': {'reward': [{'name': 'env', 'train': {'reward': {'mode':
                                                                                  'env'}}}]},
        'budgets': {'reduced': {'steps': 100, 'seeds': 1, 'eval_episodes': 1}}}


@pytest.mark.parametrize('change, message', [
    ({'budgets': {'reduced': {'steps': 0, 'seeds': 1, 'eval_episodes': 1}}}, 'steps=0'),
    ({'budgets': {'reduced': {'steps': 10, 'seed': 1}}}, 'budgets.reduced.seed is not'),
    ({'default_budget': 'huge'}, "default_budget='huge'"),
    ({'figure_by': 'lr'}, "figure_by='lr'"),
    ({'axes': {'reward': [{'name': 'x', 'train': {'reward': {'mode': 'bogus'}}}]}},
     "run reward=x: mode='bogus'"),
    ({'axes': {'reward': [{'name': 'x', 'train': {'algoo': 'ppo'}}]}}, 'algoo is not'),
    ({'axes': {'reward': [{'name': 'a b'}]}}, "name='a b'"),
    ({'colour': 'red'}, 'colour is not a known parameter'),
])
def test_a_bad_experiment_config_is_one_line_naming_the_field(change, message, tmp_path):
    with pytest.raises(ConfigError) as err:
        load_experiment(_write(tmp_path, {**GOOD, **change}))
    assert message in str(err.value) and '\n' not in str(err.value)


def test_the_episode_log_drops_what_came_after_the_checkpoint(tmp_path):
    path = tmp_path / 'episodes.csv'
    log = EpisodeLog(path, 0, 2)
    for t in range(1, 7):
        log.add(t % 2, {'distance_m': 0.5, 'env_reward': 1.0}, t)
        log.add(t % 2, {'distance_m': 0.1, 'env_reward': 1.5,
                        'episode': {'r': 3.0, 'l': 2}}, t)
    log.close()
    rows = read_episode_log(path)
    assert len(rows) == 6
    assert rows['env_return'][0] == pytest.approx(2.5)
    assert rows['mean_distance_m'][0] == pytest.approx(0.3)
    assert rows['final_distance_m'][0] == pytest.approx(0.1)
    EpisodeLog(path, 4, 2).close()  # resumed from a checkpoint at step 4
    assert list(read_episode_log(path)['timesteps']) == [1, 2, 3, 4]


def _experiment(args, **kwargs):
    return subprocess.Popen([sys.executable, '-m', 'quad_rl.cli', 'experiment', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            **kwargs)


def _check_outputs(directory: Path, rows: int) -> None:
    lines = (directory / 'results.csv').read_text().splitlines()
    assert len(lines) == rows + 1
    table = (directory / 'results.md').read_text()
    assert table.count('\n| ') == rows + 1  # header and one line a row
    for figure in ('training.png', 'evaluation.png'):
        assert (directory / figure).read_bytes()[:4] == b'\x89PNG'


@pytest.mark.slow
@pytest.mark.parametrize('name, rows', [('fig4_single_pid', 6), ('fig7_12_disturbances', 48),
                                        ('fig13_wind', 18)])
def test_each_study_runs_end_to_end_at_its_tiny_budget(ros_env, name, rows, tmp_path):
    proc = _experiment([name, '--budget', 'tiny', '--out', str(tmp_path)], env=ros_env)
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-3000:]
    directory = tmp_path / name / 'tiny'
    _check_outputs(directory, rows)
    for result in directory.glob('runs/*/seed_0/result.json'):
        summary = json.loads(result.read_text())
        for condition in summary['conditions'].values():
            assert 0.0 <= condition['mean_distance_last_5s_m'] < 10.0
            assert condition['mean_rotor_rpm'] > 0


@pytest.mark.slow
def test_an_interrupted_experiment_finishes_only_what_was_missing(ros_env, tmp_path):
    args = ['fig5_6_learning_rates', '--budget', 'tiny', '--jobs', '1', '--out', str(tmp_path)]
    runs = tmp_path / 'fig5_6_learning_rates' / 'tiny' / 'runs'
    proc = _experiment(args, env=ros_env)
    try:
        wait_for(lambda: len(list(runs.glob('*/*/result.json'))) >= 2
                 or proc.poll() is not None, 300, 'two runs did not finish')
    except AssertionError:
        proc.kill()  # its runs die with it
        raise
    assert proc.poll() is None, proc.communicate()[0][-3000:]
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out[-3000:]
    finished = {p: p.stat().st_mtime_ns for p in runs.glob('*/*/result.json')}
    assert 2 <= len(finished) < 6, out[-3000:]
    assert 'run the same command again' in out
    # nothing of the interrupted runs is left running
    assert not [p for p in os.popen('ps -eo args').read().splitlines()
                if '--job' in p and str(tmp_path) in p]

    proc = _experiment(args, env=ros_env)
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-3000:]
    assert f'({len(finished)} already finished), {6 - len(finished)} to run' in out
    assert out.count('  finished ') == 6 - len(finished)
    assert {p: p.stat().st_mtime_ns for p in finished} == finished  # not redone
    assert len(list(runs.glob('*/*/result.json'))) == 6
    _check_outputs(tmp_path / 'fig5_6_learning_rates' / 'tiny', 6)


def test_a_changed_config_does_not_reuse_old_runs(ros_env, tmp_path):
    path = _write(tmp_path, GOOD)
    exp = load_experiment(path)
    run = plan(exp, 'reduced', tmp_path / 'out')[0]
    run.directory.mkdir(parents=True)
    (run.directory / 'job.json').write_text(json.dumps({'train': {'seed': 99}}))
    proc = _experiment([str(path), '--out', str(tmp_path / 'out')], env=ros_env)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert 'holds another config' in out and str(run.directory / 'job.json') in out
