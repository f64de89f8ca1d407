"""quad-rl tune: the equal-budget search per reward variant. Its config checked whole (one
line per bad value, nothing written), the starts it tunes on disjoint from every reported
one, the round-robin order, and a real tiny search (2 variants x 2 trials x 256 steps, one
evaluation episode, each trial a child process) stopped with a trial left RUNNING and
resumed: its log, its best.yaml, the trial redone with its parameters, and the objective
measured on the tuning starts."""

import contextlib
import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from quad_rl.learning import robustness
from quad_rl.config import ConfigError, FIRST_EVAL_SEED, merge
from quad_rl.experiments import tuning
from quad_rl.experiments.jobs import write_job
from quad_rl.experiments.tune_cli import main as tune_main
from quad_rl.paths import config_dir
from quad_rl.learning.train_config import TrainConfig, load_train_config

# Two variants, the tiny budget of the studies (256 steps, one env, one evaluation episode)
# and a space whose batches divide a one-env rollout.
TINY = {
    'name': 'tiny', 'base': 'train_hover.yaml',
    'train': {'reward': {'q_min': 0.0}, 'n_envs': 1}, 'trial': {'graph': 'in-process'},
    'variants': [{'name': 'original', 'train': {'reward': {'mode': 'env'}}},
                 {'name': 'attention', 'train': {'reward': {'mode': 'frozen'}}}],
    'trials': 2, 'steps': 256, 'train_seed': 1000,
    'tuning_starts': {'first': 20000, 'episodes': 1},
    'final_starts': {'first': 40000, 'episodes': 1},
    'sampler': {'seed': 0, 'n_startup_trials': 1},
    'space': {'learning_rate': {'log_uniform': [1.0e-4, 3.0e-3]},
              'n_steps': {'choices': [64, 128]}, 'batch_size': {'choices': [32, 64]},
              'gamma': {'choices': [0.98, 0.99]},
              'policy_kwargs.log_std_init': {'uniform': [-2.0, 0.0]}}}
# The interrupted trial the resume must redo: parameters the sampler would not ask for.
PLANTED = {'learning_rate': 1.0e-4, 'n_steps': 128, 'batch_size': 64, 'gamma': 0.99,
           'policy_kwargs.log_std_init': -1.0}


def _write(folder: Path, config: dict, name: str = 'tiny.yaml') -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def _changed(change: dict) -> dict:
    config = merge(TINY, {})
    for key, value in change.items():
        if value is None:
            config.pop(key)
        else:
            config[key] = value
    return config


# --- the config ----------------------------------------------------------------------------

@pytest.mark.parametrize('change, message', [
    ({'variants': []}, 'variants=[] is invalid: expected a list of at least one variant'),
    ({'variants': [{'name': 'a b'}]}, "name='a b' is invalid"),
    ({'variants': [{'name': 'x'}, {'name': 'x'}]}, "variants=['x', 'x'] is invalid"),
    ({'variants': [{'name': 'x', 'train': {'reward': {'mode': 'bogus'}}}]},
     "variant x: mode='bogus' is invalid"),
    ({'trials': 0}, 'trials=0 is invalid'),
    ({'steps': -5}, 'steps=-5 is invalid'),
    ({'trails': 3}, 'trails is not a known parameter'),
    ({'base': 'nope.yaml'}, "base='nope.yaml' is invalid"),
    ({'attention_seed': 'sometimes'}, "attention_seed='sometimes' is invalid"),
    ({'sampler': {'seed': -1}}, 'sampler.seed=-1 is invalid'),
    ({'space': {}}, 'space={} is invalid'),
    ({'space': {'learning_rate': {'normal': [0, 1]}}}, 'space.learning_rate='),
    ({'space': {'learning_rate': {'log_uniform': [0.0, 1.0]}}},
     'space.learning_rate.log_uniform=[0.0, 1.0] is invalid: expected low > 0'),
    ({'space': {'gamma': {'uniform': [0.99, 0.9]}}}, 'space.gamma.uniform=[0.99, 0.9]'),
    ({'space': {'learnin_rate': {'uniform': [0.1, 0.2]}}},
     'variant original: hyperparameters.learnin_rate is not a known parameter'),
    ({'space': {'n_steps': {'uniform': [64, 128]}}}, 'hyperparameters.n_steps=64.0 is invalid'),
    # 100 x 1 env is no multiple of 32: some minibatches would be cut short
    ({'space': {'n_steps': {'choices': [64, 100]}, 'batch_size': {'choices': [32]}}},
     'space.batch_size=[32] is invalid: expected batch sizes > 1 dividing every rollout'),
    ({'tuning_starts': {'first': 10005, 'episodes': 20}}, 'tuning_starts='),
    ({'tuning_starts': {'first': -1}}, 'tuning_starts.first=-1 is invalid'),
])
def test_a_bad_tuning_config_is_one_line_naming_the_value(change, message, tmp_path):
    with pytest.raises(ConfigError) as exc:
        tuning.load_search(_write(tmp_path, _changed(change)))
    assert message in str(exc.value) and '\n' not in str(exc.value), str(exc.value)


@pytest.mark.parametrize('args, message', [
    (['--trials', '0'], '--trials=0 is invalid: expected an integer > 0'),
    (['--steps', 'many'], "argument --steps: 'many' is invalid: expected an integer"),
    (['--jobs', '0'], 'jobs=0 is invalid: expected an integer > 0'),
    (['--trails', '3'], 'unrecognized arguments: --trails 3'),
    ([], None),  # the config itself is bad
])
def test_the_command_line_says_a_bad_value_in_one_line_and_writes_nothing(
        args, message, tmp_path, capsys):
    config = TINY if message else _changed({'steps': 0})
    out = tmp_path / 'out'
    with pytest.raises(SystemExit) if args[:1] in (['--steps'], ['--trails']) else \
            contextlib.nullcontext() as exited:
        code = tune_main([str(_write(tmp_path, config)), '--out', str(out), *args])
    code = exited.value.code if exited is not None else code
    err = capsys.readouterr().err
    assert code == 2 and err.count('\n') == 1, err
    assert err.startswith('quad-rl tune: error: ')
    assert (message or 'steps=0 is invalid: expected an integer in [1, ') in err, err
    assert not out.exists()


def test_the_tuning_and_final_starts_are_disjoint_from_the_reported_ones():
    search = tuning.load_search('ppo_rewards')
    tuned, final = set(search.tuning.seeds), set(search.final.seeds)
    reported = set(TrainConfig().eval_seeds) | set(range(FIRST_EVAL_SEED, FIRST_EVAL_SEED + 20))
    table = set(range(robustness.FIRST_SEED, robustness.FIRST_SEED + 20))
    assert tuning.ROBUSTNESS_FIRST_SEED == robustness.FIRST_SEED
    assert len(tuned) == 20 and len(final) == 20
    assert not tuned & reported and not final & reported
    assert not tuned & table and not final & table and not tuned & final
    for variant in search.variants:  # what every trial is evaluated on: the tuning starts
        for slot in (0, search.cfg.trials - 1):
            cfg = search.trial_config(variant, slot, {})
            assert cfg.eval_seeds == sorted(tuned)
            envs = set(range(cfg.seed, cfg.seed + cfg.n_envs))  # each env's first start
            assert not envs & (tuned | final | reported | table) and min(envs) >= 1000


@pytest.mark.parametrize('change, message', [
    ({'tuning_starts': {'first': 10019, 'episodes': 2}},
     "expected starts disjoint from the studies' evaluation starts (seeds 10000-10019)"),
    ({'final_starts': {'first': 30000, 'episodes': 20}},
     "final_starts={'first': 30000, 'episodes': 20} is invalid: expected starts disjoint "
     "from the robustness table's starts (seeds 30000-30019)"),
    ({'final_starts': {'first': 19990, 'episodes': 11}},
     'expected starts disjoint from the tuning starts (seeds 20000-20000)'),
    ({'train_seed': 998}, 'disjoint from the training seeds of the studies (seeds 0-999)'),
    ({'train_seed': 19999}, 'disjoint from the tuning starts (seeds 20000-20000)'),
])
def test_overlapping_starts_or_training_seeds_are_refused(change, message, tmp_path):
    with pytest.raises(ConfigError, match='is invalid') as exc:
        tuning.load_search(_write(tmp_path, _changed(change)))
    assert message in str(exc.value), str(exc.value)


def test_the_shipped_search_tunes_every_reward_alike():
    search = tuning.load_search('ppo_rewards')
    assert [v.name for v in search.variants] == ['original', 'mean', 'attention', 'focused']
    assert (search.cfg.trials, search.cfg.steps) == (16, 100000)
    assert search.cfg.base == 'train_hover.yaml'
    rewards = {v.name: search.trial_config(v, 3, {}).reward for v in search.variants}
    assert {n: r['mode'] for n, r in rewards.items()} == {
        'original': 'env', 'mean': 'mean_pid', 'attention': 'frozen', 'focused': 'frozen'}
    assert all(r['q_min'] == 0.0 and r['seed'] == 1003 for r in rewards.values())
    assert rewards['focused']['attention_tokens'] == 'pid_terms'
    assert rewards['focused']['attention_focus'] == 2.0
    cfg = search.trial_config(search.variants[0], 3, {})
    assert (cfg.graph, cfg.total_timesteps, cfg.eval_every_steps, cfg.stop_distance_m,
            cfg.seed) == ('in-process', 100000, 0, 0.0, 1003)
    space = {p.name: p.describe() for p in search.space}
    assert space == {'learning_rate': {'log_uniform': [1e-4, 3e-3]},
                     'n_steps': {'choices': [256, 512, 1024, 2048]},
                     'batch_size': {'choices': [64, 128, 256, 512]},
                     'gamma': {'choices': [0.98, 0.99, 0.995, 0.999]},
                     'gae_lambda': {'choices': [0.9, 0.95, 0.98]},
                     'ent_coef': {'log_uniform': [1e-5, 1e-2]},
                     'policy_kwargs.log_std_init': {'uniform': [-2.0, 0.0]}}
    # The recipe's log_std_init is where the space puts it (policy_kwargs), so it is replaced.
    shipped = yaml.safe_load((config_dir() / 'train_hover.yaml').read_text())
    assert 'log_std_init' in shipped['hyperparameters']['policy_kwargs']
    point = search.trial_config(search.variants[0], 0, {'policy_kwargs.log_std_init': -0.5})
    assert point.hyperparameters['policy_kwargs'] == {'log_std_init': -0.5}


def test_variants_advance_round_robin_so_any_stop_leaves_equal_budgets():
    a, b, c = (tuning.Variant(name=n) for n in 'abc')
    assert tuning.round_robin([a, b, c], 2, {}) == [(0, a), (0, b), (0, c), (1, a), (1, b),
                                                    (1, c)]
    # resumed: a finished trial 0 and 1, b trial 0, c nothing
    order = tuning.round_robin([a, b, c], 3, {'a': {0, 1}, 'b': {0}})
    assert order == [(0, c), (1, b), (1, c), (2, a), (2, b), (2, c)]
    for stop in range(len(order) + 1):  # wherever it stops, every variant within one trial
        counts = {'a': 2, 'b': 1, 'c': 0}
        for _, v in order[:stop]:
            counts[v.name] += 1
        if stop >= 3:
            assert max(counts.values()) - min(counts.values()) <= 1, (stop, counts)


# --- a real tiny search, interrupted and resumed ------------------------------------------

def _tune(args: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = tune_main(args)
    return code, out.getvalue()


@pytest.fixture(scope='module')
def searched(tmp_path_factory):
    """The tiny search, found with trial 0 of variant original left RUNNING by a search that
    was stopped while its child trained (asked with the planted parameters, its job.json
    written), run to the end: 2 trials of each variant."""
    folder = tmp_path_factory.mktemp('tune')
    config, out = _write(folder, TINY), folder / 'out'
    search = tuning.load_search(config)
    studies = tuning.open_studies(search, out)
    studies['original'].enqueue_trial(PLANTED, user_attrs={'slot': 0})
    planted = tuning.TrialRun(search.variants[0], 0)
    tuning.SearchState(search, studies, out, print).ask(planted)
    write_job(planted, {})
    assert planted.params == PLANTED
    assert [t.state.name for t in studies['original'].get_trials()] == ['RUNNING']
    code, output = _tune([str(config), '--out', str(out)])
    assert code == 0, output
    return {'config': config, 'out': out, 'search': search, 'output': output}


def _log(out: Path, variant: str) -> list[dict]:
    with (out / variant / 'search_log.csv').open() as f:
        return list(csv.DictReader(f))


def _complete_trials(out: Path, variant) -> list:
    return [t for t in tuning.open_study(tuning.study_path(out, variant), variant.name)
            .get_trials() if t.state.name == 'COMPLETE']


def test_the_trials_started_round_robin(searched):
    out, search = searched['out'], searched['search']
    started = sorted(((t.datetime_start, t.user_attrs['slot'], v.name)
                      for v in search.variants for t in tuning.open_study(
                          tuning.study_path(out, v), v.name).get_trials()
                      if t.state.name == 'COMPLETE'))
    assert [(slot, name) for _, slot, name in started] == [
        (0, 'original'), (0, 'attention'), (1, 'original'), (1, 'attention')]
    lines = [line.split(':')[0].strip() for line in searched['output'].splitlines()
             if ' trial ' in line and '->' in line]
    assert lines == ['original trial 0 [1/2]', 'attention trial 0 [1/2]',
                     'original trial 1 [2/2]', 'attention trial 1 [2/2]']
    assert 'after 1 trial(s) each, best: original ' in searched['output']
    assert 'after 2 trial(s) each, best: original ' in searched['output']


def test_the_search_log_and_best_yaml_are_written(searched):
    out, search = searched['out'], searched['search']
    names = [p.name for p in search.space]
    for variant in search.variants:
        rows = _log(out, variant.name)
        assert list(rows[0]) == ['trial', 'number', 'state', *names, 'value', 'crashes',
                                 'train_seed', 'steps', 'wall_s', 'commit']
        done = [r for r in rows if r['state'] == 'COMPLETE']
        assert [r['trial'] for r in done] == ['0', '1']
        assert [r['train_seed'] for r in done] == ['1000', '1001']  # one seed per trial
        assert all(int(r['steps']) == 256 and float(r['wall_s']) > 0 and len(r['commit']) >= 40
                   for r in done)
        best = min(done, key=lambda r: float(r['value']))
        recipe = load_train_config(out / variant.name / 'best.yaml')
        params = {n: yaml.safe_load(best[n]) for n in names}
        shipped = yaml.safe_load((config_dir() / 'train_hover.yaml').read_text())
        assert recipe.hyperparameters == merge(shipped['hyperparameters'],
                                               tuning.nested(params))
        reward = merge({'q_min': 0.0}, variant.train['reward'])
        assert recipe.reward == merge(shipped['reward'], reward)
        # the recipe itself, not the trial's settings: its own budget, graph, seeds
        assert (recipe.total_timesteps, recipe.graph, recipe.eval_seeds) == (
            shipped['total_timesteps'], shipped['graph'], TrainConfig().eval_seeds)
        header = ' '.join(line[2:] for line in (out / variant.name / 'best.yaml')
                          .read_text().splitlines() if line.startswith('# '))
        assert f'trial {best["trial"]},' in header and 'seeds 40000-40000' in header
    summary = list(csv.DictReader((out / 'summary.csv').open()))
    assert [(r['variant'], r['trials']) for r in summary] == [('original', '2'),
                                                              ('attention', '2')]


def test_an_interrupted_trial_is_redone_with_its_parameters(searched):
    out = searched['out']
    rows = [r for r in _log(out, 'original') if r['trial'] == '0']
    assert [r['state'] for r in rows] == ['INTERRUPTED', 'COMPLETE']
    for row in rows:
        assert {k: yaml.safe_load(row[k]) for k in PLANTED} == PLANTED
        assert row['train_seed'] == '1000'
    assert 'original: redoing interrupted or failed trial(s) 0 with the same parameters' \
        in searched['output']
    assert [r['state'] for r in _log(out, 'attention')] == ['COMPLETE', 'COMPLETE']
    job = json.loads((out / 'original' / 'trials' / 'trial_00' / 'job.json').read_text())
    assert job['train']['hyperparameters']['learning_rate'] == PLANTED['learning_rate']
    assert (out / 'original' / 'trials' / 'trial_00' / 'result.json').exists()


def test_the_objective_is_the_mean_distance_on_the_tuning_starts(searched):
    from quad_rl.learning.evaluation import evaluate
    out, search = searched['out'], searched['search']
    for variant in search.variants:
        for t in _complete_trials(out, variant):
            folder = out / variant.name / 'trials' / f'trial_{t.user_attrs["slot"]:02d}'
            result = json.loads((folder / 'eval.json').read_text())
            assert [e['seed'] for e in result['episodes']] == [20000]
            assert t.value == result['mean_distance_last_5s_m']
    # a trial's policy flown again here from the tuning start gives its value; from the
    # first start the studies report on it does not
    trial = _complete_trials(out, search.variants[0])[0]
    folder = out / 'original' / 'trials' / f'trial_{trial.user_attrs["slot"]:02d}'
    cfg = load_train_config(folder / 'config.yaml')
    norm = {'vecnorm_path': folder / 'final_vecnormalize.pkl'}
    on = {seed: evaluate(folder / 'final.zip', cfg, [seed], **norm)['mean_distance_last_5s_m']
          for seed in (20000, FIRST_EVAL_SEED)}
    assert on[20000] == trial.value and on[FIRST_EVAL_SEED] != trial.value


def test_a_finished_search_runs_nothing_and_another_search_is_refused(searched, capsys):
    config, out = str(searched['config']), str(searched['out'])
    db = searched['out'] / 'original' / 'study.db'
    before = db.stat().st_mtime_ns
    code, text = _tune([config, '--out', out, '--dry-run'])
    assert code == 0 and '2 finished, 0 left' not in text and '4 finished, 0 left' in text
    code, _ = _tune([config, '--out', out, '--steps', '128'])
    err = capsys.readouterr().err
    assert code == 2 and err.count('\n') == 1, err
    assert 'holds another search than tiny asks for now' in err
    assert db.stat().st_mtime_ns == before


def test_help_waits_for_no_heavy_import():
    code = ('import sys\nfrom quad_rl.cli import main\ntry:\n    main(["tune", "--help"])\n'
            'except SystemExit:\n    pass\n'
            "print(sorted(m for m in ('torch', 'stable_baselines3', 'pybullet', 'optuna', "
            "'rclpy', 'matplotlib') if m in sys.modules))")
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'usage: quad-rl tune' in proc.stdout and proc.stdout.strip().endswith('[]')
