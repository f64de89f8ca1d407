"""Experiments: the grid and its configs, the statistics, resuming after an interruption, and
every shipped study end to end at its tiny budget over the graph."""

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from quad_rl.config import ConfigError, merge
from quad_rl.experiments import runner
from quad_rl.experiments.cli import main as experiment_main
from quad_rl.experiments.plan import load_experiment, plan, select
from quad_rl.experiments.results import contrasts, verdict, write_results
from quad_rl.analysis.stats import holm, mean_ci, wilson
from quad_rl.learning.training import EpisodeLog, read_episode_log
from waits import wait_for

CONFIGS = sorted(p.stem for p in (Path(__file__).parent.parent / 'config' / 'experiments')
                 .glob('*.yaml'))


def test_the_shipped_studies_are_the_papers_and_the_primary_contrasts():
    assert CONFIGS == ['attention_k', 'attention_primary', 'attention_recipe', 'fig13_wind',
                       'fig4_single_pid', 'fig5_6_learning_rates', 'fig7_12_disturbances']


@pytest.mark.parametrize('name, runs, algos', [
    ('fig4_single_pid', 6 * 5, {'ppo'}),
    ('fig5_6_learning_rates', 2 * 3 * 5, {'ppo'}),
    ('fig7_12_disturbances', 3 * 4 * 5, {'a2c', 'sac', 'ppo'}),
    ('fig13_wind', 3 * 2 * 5, {'a2c', 'sac', 'ppo'}),
    ('attention_primary', 5 * 2 * 10, {'ppo'}),
    ('attention_k', 3 * 10, {'ppo'}),
    ('attention_recipe', 3 * 10, {'ppo'}),
])
def test_each_grid_is_variants_times_seeds_with_its_overrides(name, runs, algos, tmp_path):
    exp = load_experiment(name)
    budget = 'reduced' if 'reduced' in exp.budgets else exp.default_budget
    grid = plan(exp, budget, tmp_path)
    assert len(grid) == runs
    assert {run.cfg.algo for run in grid} == algos
    assert len({run.directory for run in grid}) == runs
    assert {run.seed for run in grid} == set(range(exp.budgets[budget].seeds))
    assert all(run.cfg.total_timesteps == exp.budgets[budget].steps for run in grid)
    # attention_seed: run gives each run the attention initialisation of its seed
    assert all(run.cfg.reward.get('seed', 0) == (run.seed if exp.attention_seed == 'run' else 0)
               for run in grid)
    for run in grid:  # the study's and each level's overrides reached the run's config
        for overrides in [exp.train] + [level.train for level in run.variant]:
            for key, value in overrides.items():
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


def test_the_wilson_interval_is_statsmodels():
    from statsmodels.stats.proportion import proportion_confint
    for k, n in [(0, 5), (1, 5), (5, 5), (3, 20), (17, 40), (0, 1)]:
        assert wilson(k, n) == pytest.approx(proportion_confint(k, n, method='wilson'),
                                             abs=1e-12)
    lo, hi = wilson(0, 5)  # never the collapsed 0.00 ± 0.00 of the normal interval
    assert lo == pytest.approx(0.0, abs=1e-15) and hi > 0.4
    assert np.isnan(wilson(0, 0)).all()


def test_holm_against_a_worked_example():
    # p sorted: 0.005 (x4 = 0.02), 0.01 (x3 = 0.03), 0.03 (x2 = 0.06), 0.04 (x1 = 0.04, held
    # at 0.06 by the step-down's monotonicity)
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    from statsmodels.stats.multitest import multipletests
    p = np.random.default_rng(0).uniform(0, 0.2, 9)
    assert holm(p) == pytest.approx(multipletests(p, method='holm')[1])
    out = holm([0.02, float('nan'), 0.5])  # a contrast without a test does not count
    assert out[0] == pytest.approx(0.04) and np.isnan(out[1]) and out[2] == pytest.approx(0.5)


def test_verdicts_read_the_adjusted_p_and_the_direction():
    assert verdict('less', 0.1, 0.3, 0.01) == 'holds'
    assert verdict('less', 0.3, 0.1, 0.01) == 'contradicted'
    assert verdict('greater', 0.3, 0.1, 0.01) == 'holds'
    assert verdict('less', 0.1, 0.3, 0.05) == 'not shown'
    assert verdict('less', 0.1, 0.3, float('nan')) == 'not shown'


def test_contrasts_are_welch_tests_over_the_finished_seeds(tmp_path):
    exp = load_experiment(_write(tmp_path, {
        **GOOD, 'axes': {'reward': [{'name': n, 'train': {'reward': {'mode': m}}}
                                    for n, m in (('env', 'env'), ('mean', 'mean_pid'))]},
        'budgets': {'reduced': {'steps': 100, 'seeds': 4, 'eval_episodes': 2}},
        'contrasts': [{'name': 'mean_closer', 'a': {'reward': 'mean'}, 'b': {'reward': 'env'}},
                      {'name': 'env_closer', 'a': {'reward': 'env'}, 'b': {'reward': 'mean'}},
                      {'name': 'rpm', 'a': {'reward': 'mean'}, 'b': {'reward': 'env'},
                       'metric': 'rotor_rpm'}]}))
    runs = plan(exp, 'reduced', tmp_path / 'out')
    distances = {'env': [0.30, 0.35, 0.28, 0.33], 'mean': [0.10, 0.12, 0.09, 0.11]}
    for run in runs[:-1]:  # the last seed of 'mean' did not finish
        name = run.variant[0].name
        run.directory.mkdir(parents=True)
        summary = {'mean_distance_last_5s_m': distances[name][run.seed], 'crashes': 0,
                   'crash_rate': 0.0, 'mean_rotor_rpm': 14000.0 + run.seed}
        (run.directory / 'result.json').write_text(json.dumps(
            {'train_steps': 100, 'train_wall_s': 1.0, 'train_steps_per_s': 100.0,
             'conditions': {'none': summary}}))
    rows = {r['contrast']: r for r in contrasts(exp, runs, {})}
    t, p = stats.ttest_ind(distances['mean'][:3], distances['env'], equal_var=False)
    first = rows['mean_closer']
    assert (first['n_a'], first['n_b']) == (3, 4)
    assert first['t'] == pytest.approx(t) and first['p'] == pytest.approx(p)
    # the two distance contrasts share the smallest p: Holm multiplies it by all three
    assert first['p_holm'] == pytest.approx(3 * p)
    assert first['verdict'] == 'holds' and rows['env_closer']['verdict'] == 'contradicted'
    assert rows['rpm']['p'] > 0.05 and rows['rpm']['verdict'] == 'not shown'


def test_only_runs_some_variants_and_their_contrasts_are_the_ones_tested(tmp_path, capsys):
    modes = {'env': 'env', 'mean': 'mean_pid', 'soft': 'softmin'}
    exp = load_experiment(_write(tmp_path, {
        **GOOD, 'axes': {
            'reward': [{'name': n, 'train': {'reward': {'mode': m}}} for n, m in modes.items()],
            'clip': [{'name': n, 'train': {'reward': {'q_min': q}}}
                     for n, q in (('printed', -10.0), ('zero', 0.0))]},
        'budgets': {'reduced': {'steps': 100, 'seeds': 3, 'eval_episodes': 1}},
        'contrasts': [{'name': 'mean_closer', 'a': {'reward': 'mean', 'clip': 'zero'},
                       'b': {'reward': 'env', 'clip': 'zero'}},
                      {'name': 'soft_closer', 'a': {'reward': 'soft', 'clip': 'zero'},
                       'b': {'reward': 'env', 'clip': 'zero'}}]}))
    runs = plan(exp, 'reduced', tmp_path / 'out')
    chosen = select(exp, runs, ['reward=mean,env', 'clip=zero'])
    assert sorted((run.variant_name, run.seed) for run in chosen) == [
        (name, seed) for name in ('zero__env', 'zero__mean') for seed in range(3)]  # yaml order
    assert select(exp, runs, []) == runs
    for run in chosen:  # what a study run with that --only leaves
        run.directory.mkdir(parents=True)
        distance = 0.1 * run.variant_name.endswith('env') + 0.01 * run.seed
        summary = {'mean_distance_last_5s_m': distance, 'crashes': 0, 'crash_rate': 0.0,
                   'mean_distance_last_5s_m_uncrashed': distance, 'mean_rotor_rpm': 14000.0}
        (run.directory / 'result.json').write_text(json.dumps({'conditions': {'none': summary}}))
        np.savez(run.directory / 'eval_none.npz', distance_m=np.full((1, 150), distance))
    rows = {r['contrast']: r for r in contrasts(exp, runs, {})}
    assert rows['mean_closer']['verdict'] == 'holds' and (
        rows['mean_closer']['p_holm'] == pytest.approx(rows['mean_closer']['p']))  # one test
    assert rows['soft_closer']['n_a'] == 0 and rows['soft_closer']['verdict'] == 'not run'
    write_results(exp, 'reduced', runs, {run.directory: np.zeros(0) for run in runs}, tmp_path)
    text = (tmp_path / 'results.md').read_text()
    assert "Holm-adjusted over the 1 of the study's 2 contrasts that have a p" in text
    assert '| 0/3 |' in text and '| 3/3 |' in text  # each variant's seeds, finished or not
    for bad, message in (('lr=0.1', "--only='lr=0.1' is invalid: expected AXIS=LEVEL[,LEVEL"
                                    "...] with an axis of clip, reward"),
                         ('reward=pid', "--only reward='pid' is invalid: expected one of env, "
                                        "mean, soft")):
        assert experiment_main([str(tmp_path / 'exp.yaml'), '--only', bad, '--dry-run']) == 2
        assert capsys.readouterr().err == f'quad-rl experiment: error: {message}\n'
    experiment_main([str(tmp_path / 'exp.yaml'), '--only', 'reward=soft', '--dry-run',
                     '--out', str(tmp_path / 'out')])
    assert capsys.readouterr().out.count('todo') == 6  # soft's 3 seeds under both clips


def test_a_study_runs_seed_by_seed_so_a_stopped_one_has_every_variant(
        tmp_path, capsys, monkeypatch):
    """Runs start seed by seed: every variant's seed 0, then every variant's seed 1, so a
    study stopped after its first third has a seed of each reward rather than all of the
    first reward's. --dry-run lists them in that order."""
    seed_major = [(reward, f'seed_{seed}') for seed in range(2)
                  for reward in ('original', 'mean', 'focused')]
    out = tmp_path / 'out'
    assert experiment_main(['attention_recipe', '--budget', 'tiny', '--dry-run',
                            '--out', str(out)]) == 0
    listed = [Path(line.split()[1]) for line in capsys.readouterr().out.splitlines()
              if line.startswith('todo')]
    assert [(d.parent.name, d.name) for d in listed] == seed_major

    started = []

    class Recording(runner.LocalPool):
        def run(self, pending, evaluations, report, stopping):
            started.extend((run.directory.parent.name, run.directory.name) for run in pending)
            return []
    monkeypatch.setattr(runner, 'LocalPool', Recording)
    exp = load_experiment('attention_recipe')  # a shipped study by name, as the CLI takes it
    assert runner.run_experiment(exp, 'tiny', out, 1, progress=False) == 0
    assert started == seed_major


def test_training_metrics_separate_short_episodes_from_time_spent_far(tmp_path):
    """Under a reward that pays for ending early, a run's episodes are short and near: the
    per-episode mean distance rewards that, the time-weighted one and the length do not."""
    from quad_rl.learning.training import EPISODE_COLUMNS, read_episode_log
    exp = load_experiment(_write(tmp_path, {
        **GOOD, 'budgets': {'reduced': {'steps': 100, 'seeds': 2, 'eval_episodes': 1}},
        'contrasts': [{'name': m, 'a': {'reward': 'env'}, 'b': {'reward': 'env'}, 'metric': m}
                      for m in ('train_distance_m', 'train_distance_tw_m',
                                'train_episode_steps')]}))
    runs = plan(exp, 'reduced', tmp_path / 'out')
    # (timesteps, length, mean distance): one episode before the last tenth, then in it a
    # short near episode and a long far one.
    episodes = [(100, 240, 0.9), (950, 10, 0.1), (1000, 230, 0.5)]
    logs = {}
    for run in runs:
        run.directory.mkdir(parents=True)
        (run.directory / 'result.json').write_text(json.dumps({'conditions': {}}))
        path = run.directory / 'episodes.csv'
        path.write_text(','.join(EPISODE_COLUMNS) + '\n' + ''.join(
            f'{t},0,{n},0,0,{d},{d}\n' for t, n, d in episodes))
        logs[run.directory] = read_episode_log(path)
    rows = {r['contrast']: r for r in contrasts(exp, runs, logs)}
    assert rows['train_distance_m']['mean_a'] == pytest.approx((0.1 + 0.5) / 2)
    assert rows['train_distance_tw_m']['mean_a'] == pytest.approx((10 * 0.1 + 230 * 0.5) / 240)
    assert rows['train_episode_steps']['mean_a'] == pytest.approx(120)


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
    ({'attention_seed': 'random'}, "attention_seed='random' is invalid: expected fixed or run"),
    ({'contrasts': [{'name': 'c', 'a': {'reward': 'env'}, 'b': {'reward': 'pid'}}]},
     "contrasts[0].b.reward='pid' is invalid: expected one of env"),
    ({'contrasts': [{'name': 'c', 'a': {}, 'b': {'reward': 'env'}}]},
     'contrasts[0].a={} is invalid: expected a level for each axis (reward)'),
    ({'contrasts': [{'name': 'c', 'a': {'reward': 'env'}, 'b': {'reward': 'env'},
                     'metric': 'speed'}]}, "metric='speed'"),
    ({'contrasts': [{'name': 'c', 'a': {'reward': 'env'}, 'b': {'reward': 'env'},
                     'condition': 'gale'}]}, "contrasts[0].condition='gale'"),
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
    table = (directory / 'results.md').read_text().split('## Contrasts')[0]
    assert table.count('\n| ') == rows + 1  # header and one line a row
    for figure in ('training.png', 'evaluation.png'):
        assert (directory / figure).read_bytes()[:4] == b'\x89PNG'


# fig7_12_disturbances runs what fig13_wind runs (the three algorithms, training noise, several
# evaluation conditions) at four times the runs; its grid is checked above without training.
@pytest.mark.slow
def test_a_shipped_study_runs_end_to_end_at_its_tiny_budget(ros_env, tmp_path):
    # One study: the three algorithms, two rewards and evaluation conditions beyond still air
    # (18 rows: 3 x 2 x 3); every study's grid is checked above without training.
    proc = _experiment(['fig13_wind', '--budget', 'tiny', '--out', str(tmp_path)], env=ros_env)
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-3000:]
    directory = tmp_path / 'fig13_wind' / 'tiny'
    _check_outputs(directory, 18)
    for result in directory.glob('runs/*/seed_0/result.json'):
        summary = json.loads(result.read_text())
        for condition in summary['conditions'].values():
            assert 0.0 <= condition['mean_distance_last_5s_m'] < 10.0
            assert condition['mean_rotor_rpm'] > 0


# Small studies for the backends, over the composed graph at 256 steps a run: levels of the
# learning rate, each with `seeds` seeds.
def _small_study(levels: int, seeds: int) -> dict:
    return {'name': 'small', 'base': 'train_hover.yaml',
            'axes': {'lr': [{'name': f'lr{i}', 'train': {'hyperparameters': {
                'learning_rate': 1.0e-4 * (i + 1)}}} for i in range(levels)]},
            'evaluations': {'none': {}},
            'budgets': {'tiny': {'steps': 256, 'seeds': seeds, 'eval_episodes': 1,
                                 'train': {'n_envs': 1}}},
            'default_budget': 'tiny'}


def _job_processes(tmp_path) -> list[str]:
    return [p for p in os.popen('ps -eo args').read().splitlines()
            if '--job' in p and str(tmp_path) in p]


@pytest.mark.slow
@pytest.mark.parametrize('backend', ['local', 'ray'])
def test_an_interrupted_experiment_finishes_only_what_was_missing(ros_env, backend, tmp_path):
    args = [str(_write(tmp_path, _small_study(2, 1))), '--jobs', '1', '--backend', backend,
            '--out', str(tmp_path)]
    runs = tmp_path / 'small' / 'tiny' / 'runs'
    proc = _experiment(args, env=ros_env)
    try:
        wait_for(lambda: len(list(runs.glob('*/*/result.json'))) >= 1
                 or proc.poll() is not None, 300, 'no run finished')
    except AssertionError:
        proc.kill()  # its runs die with it
        raise
    assert proc.poll() is None, proc.communicate()[0][-3000:]
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out[-3000:]
    finished = {p: p.stat().st_mtime_ns for p in runs.glob('*/*/result.json')}
    assert len(finished) == 1, out[-3000:]  # the second was in flight
    assert 'run the same command again' in out
    assert not _job_processes(tmp_path)  # nothing of the interrupted runs is left running

    proc = _experiment(args, env=ros_env)
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-3000:]
    assert '(1 already finished), 1 to run' in out and out.count('  finished ') == 1
    assert {p: p.stat().st_mtime_ns for p in finished} == finished  # not redone
    assert len(list(runs.glob('*/*/result.json'))) == 2
    _check_outputs(tmp_path / 'small' / 'tiny', 2)


@pytest.fixture
def ray_cluster(hosts, ros_env):
    """A Ray cluster on two of the namespace hosts: the head on host 0, a worker node on host
    1, one CPU each, with token authentication; yields its address and the environment to
    run a driver with (on host 0, as a driver runs on a node of its cluster). The token is
    the cluster's own, in the environment: ``ray start`` makes none, so on a machine without
    ~/.ray/auth_token (a fresh one) a head started without it fails."""
    import secrets
    env = dict(ros_env, RAY_AUTH_MODE='token', RAY_AUTH_TOKEN=secrets.token_hex(32),
               RAY_USAGE_STATS_ENABLED='0')
    ray = str(Path(sys.executable).parent / 'ray')
    address = f'{hosts.addresses[0]}:6379'
    for i, role in enumerate((['--head', '--port', '6379', '--include-dashboard', 'false'],
                              ['--address', address])):
        log = tempfile.TemporaryFile('w+')  # the hosts fixture ends what runs in the hosts
        proc = subprocess.Popen(hosts.command(i, [
            ray, 'start', '--block', '--num-cpus', '1', '--disable-usage-stats',
            '--node-ip-address', hosts.addresses[i], *role]), env=env, stdout=log,
            stderr=subprocess.STDOUT)

        def started():
            log.seek(0)
            return 'Ray runtime started' in log.read() or proc.poll() is not None
        wait_for(started, 60, f'ray start on host {i} did not start')
        assert proc.poll() is None, (log.seek(0), log.read())[1][-2000:]
    yield address, env


@pytest.mark.slow
def test_a_study_on_a_ray_cluster_gives_the_results_of_the_local_backend(
        hosts, ray_cluster, ros_env, tmp_path):
    address, env = ray_cluster
    study = str(_write(tmp_path, _small_study(2, 1)))
    proc = _experiment([study, '--jobs', '2', '--out', str(tmp_path / 'local')], env=ros_env)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    proc = subprocess.Popen(hosts.command(0, [
        sys.executable, '-m', 'quad_rl.cli', 'experiment', study, '--backend', 'ray',
        '--address', address, '--out', str(tmp_path / 'ray')]), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=env)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    assert f'2 at a time on the Ray cluster at {address} (2 node(s)' in out
    local, ray = ((tmp_path / side / 'small' / 'tiny' / 'results.csv').read_text()
                  for side in ('local', 'ray'))
    assert ray == local
    # both hosts ran runs (one CPU each, two runs in flight)
    nodes = {re.search(r'ray node \w+ \(([\d.]+)\)', log.read_text()).group(1)
             for log in (tmp_path / 'ray').glob('small/tiny/runs/*/*/job.log')}
    assert nodes == set(hosts.addresses[:2]), nodes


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
