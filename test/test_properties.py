"""Bad input by generation, not only by list (hypothesis): every parser of what a user or a
file hands in -- training and experiment YAML, ROS parameter files, disturbance parameters,
parameter changes over set_parameters, bag files -- either works or ends in one line naming
the bad value (a ConfigError, a BagError, or for the CLI exit status 2 and one stderr line);
never a traceback, a hang or a partial output file. Run with --hypothesis-show-statistics to
see how many cases each property ran."""

from __future__ import annotations

import dataclasses
import math
import shutil
import struct
from collections import Counter
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, assume, currently_in_test_context, example, given, settings
from hypothesis import event as hypothesis_event, note as hypothesis_note
from hypothesis import strategies as st

from quad_rl.config import (ConfigError, dump_yaml, from_mapping, load_ros_yaml, merge,
                            split_params)
from quad_rl.disturbances.params import parse_ros_parameters
from quad_rl.disturbances import MODELS, build_disturbance
from quad_rl.experiments.plan import (Budget, Contrast, ExperimentConfig, Level,
                                      load_experiment, plan)
from quad_rl.sim.hover_env import HoverTaskConfig
from quad_rl.paths import config_dir
from quad_rl.sim.physics import SimConfig
from quad_rl.control.pid_control import PidConfig
from quad_rl.control.reward import RewardConfig
from quad_rl.ros.nodes.controller import EpisodeConfig
from quad_rl.ros.nodes.simulator import SimulatorNodeConfig
from quad_rl.learning.train_config import ALGOS, TrainConfig, load_train_config

# The module's own profile (not loaded globally, so other modules keep theirs): no deadline on
# a shared 2-core machine, no example database in the working tree (regressions are
# @example's), and each property sets its own max_examples to keep the module near a minute.
settings.register_profile(
    'quad_rl_properties', deadline=None, database=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.filter_too_much,
                           HealthCheck.function_scoped_fixture])
PROFILE = settings.get_profile('quad_rl_properties')


def profile(max_examples: int):
    return settings(PROFILE, max_examples=max_examples)


def event(text: str) -> None:
    """Counted in --hypothesis-show-statistics (a no-op in a test without @given)."""
    if currently_in_test_context():
        hypothesis_event(text)


def note(text: str) -> None:
    if currently_in_test_context():
        hypothesis_note(text)


NAN, INF = float('nan'), float('inf')


# A line break in a name is written escaped (\\n) in a message.
ESCAPED = str.maketrans({c: repr(c)[1:-1] for c in '\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029'})


def one_line(exc: BaseException, *names: str) -> str:
    """The message of an expected error: one non-empty line that names each of ``names``."""
    message = str(exc)
    assert message.strip() and len(message.splitlines()) == 1, repr(message)
    for name in names:
        assert str(name).translate(ESCAPED) in message, (name, message)
    return message


def outcome(call, *names, what: str = ''):
    """``call()``'s result, or the ConfigError it raised (asserted one line, naming
    ``names``); any other exception fails the property. ``what`` labels the statistics."""
    try:
        result = call()
    except ConfigError as exc:
        one_line(exc, *names)
        event(f'{what}ConfigError')
        return exc
    event(f'{what}valid')
    return result


# -- generated values ------------------------------------------------------------------------

# Strings the parsers know (choices, model, node and section names) and some they do not.
WORDS = st.sampled_from(['', 'x', 'y', 'z', 'xyz', 'ppo', 'sac', 'a2c', 'dqn', 'env', 'frozen',
                         'mean_pid', 'learned', 'composed', 'in-process', 'processes',
                         'external', 'stop', 'wait', 'restart', 'sine', 'square', 'dryden',
                         'gaussian', 'random_step', 'arma_wind', 'none', 'zstd', 'q', '/quad_0',
                         'true', 'null', '1e5', '.nan', 'model', 'ros__parameters'])
TEXT = st.text(st.characters(codec='utf-8'), max_size=12)
INTS = st.one_of(st.integers(-3, 300), st.integers(),
                 st.sampled_from([0, 1, -1, 2**31, 2**32, 2**63 - 1, 2**63, -2**63 - 1]),
                 st.builds(pow, st.just(10), st.just(400)))  # no float holds it
FLOATS = st.one_of(st.floats(), st.floats(-10, 10),
                   st.sampled_from([NAN, INF, -INF, 0.0, -0.0, 1e-320, 1e308, 5e-324]))
SCALARS = st.one_of(st.none(), st.booleans(), INTS, FLOATS, WORDS, TEXT)
VALUES = st.recursive(
    SCALARS, lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.one_of(WORDS, TEXT, st.integers(-2, 2)), inner, max_size=3),
    max_leaves=8)


def plausible(default, low=None, high=None):
    """Values of the default's type (what a user means to give), some out of range."""
    if isinstance(default, bool):
        return st.booleans()
    if isinstance(default, int):
        bounds = [b for b in (low, high) if b is not None]
        return st.one_of(st.just(default), st.integers(-2, 2 * max(default, 10)),
                         st.sampled_from(bounds or [0]), INTS)
    if isinstance(default, float):
        return st.one_of(st.just(default), st.floats(0, 2 * abs(default) + 1), FLOATS)
    if isinstance(default, str):
        return st.one_of(st.just(default), WORDS, TEXT)
    if isinstance(default, list):
        element = plausible(default[0]) if default else st.one_of(INTS, FLOATS)
        return st.one_of(st.just(list(default)),
                         st.lists(element, min_size=max(len(default) - 1, 0),
                                  max_size=len(default) + 1),
                         st.lists(st.one_of(element, SCALARS), max_size=4))
    return VALUES


def mapping_of(cls, sections=None, unknown=True):
    """A mapping for the dataclass ``cls``: any subset of its fields, each a plausible value
    or anything at all (``sections``: a strategy per dict field), and maybe an unknown key."""
    default = cls()
    fields = {}
    for f in dataclasses.fields(cls):
        low, high = f.metadata.get('range', (None, None))
        value = (sections or {}).get(f.name)
        if value is None:
            value = plausible(getattr(default, f.name), low, high)
        fields[f.name] = st.one_of(value, value, value, VALUES)
    known = st.fixed_dictionaries({}, optional=fields)
    if not unknown:
        return known
    extra = st.dictionaries(st.one_of(WORDS, TEXT, st.integers()), VALUES, max_size=1)
    return st.builds(lambda k, e: {**e, **k}, known, st.one_of(st.just({}), st.just({}), extra))


def one_field_of(cls, where=''):
    """(key, value): one known field given a plausible or arbitrary value, or an unknown
    key; the error, if any, must name it."""
    default = cls()
    names = [f.name for f in dataclasses.fields(cls)]
    known = st.sampled_from(names).flatmap(lambda name: st.tuples(
        st.just(name), st.one_of(plausible(getattr(default, name)), VALUES)))
    unknown = st.tuples(st.one_of(WORDS, TEXT).filter(lambda k: k not in names), VALUES)
    return st.one_of(known, known, unknown)


def disturbance_parameters():
    """``ros__parameters`` of the disturbance node: models (names, section names, junk),
    sections for models and named instances, dotted keys."""
    names = st.one_of(st.sampled_from(sorted(MODELS)), st.sampled_from(['gust', 'wind_2']),
                      WORDS)
    sections = {name: mapping_of(cls.config_class) for name, cls in MODELS.items()}
    section = st.one_of(*sections.values()).flatmap(
        lambda m: st.fixed_dictionaries({}, optional={'model': st.one_of(names, VALUES)})
        .map(lambda extra: {**m, **extra}))
    top = st.fixed_dictionaries({}, optional={
        'models': st.one_of(st.lists(names, max_size=3), VALUES),
        'seed': plausible(0)})
    body = st.dictionaries(names, st.one_of(section, section, VALUES), max_size=3)
    dotted = st.dictionaries(st.builds(lambda a, b: f'{a}.{b}', names, st.one_of(
        st.sampled_from(['amplitude_n', 'period_s', 'axis', 'model', 'sigma_n', 'p', 'ar']),
        WORDS)), VALUES, max_size=2)
    return st.builds(lambda *parts: {k: v for p in parts for k, v in p.items()},
                     top, body, st.one_of(st.just({}), dotted))


HYPERPARAMETERS = st.dictionaries(
    st.one_of(st.sampled_from(['learning_rate', 'n_steps', 'batch_size', 'gamma', 'ent_coef',
                               'policy_kwargs', 'buffer_size', 'clip_range', 'use_sde',
                               'target_kl']), WORDS),
    st.one_of(SCALARS, VALUES), max_size=3)
TRAIN_SECTIONS = {
    'task': st.one_of(mapping_of(HoverTaskConfig), VALUES),
    'sim': st.one_of(mapping_of(SimConfig), VALUES),
    'reward': st.one_of(mapping_of(RewardConfig), VALUES),
    'hyperparameters': st.one_of(HYPERPARAMETERS, VALUES),
    'disturbance': st.one_of(disturbance_parameters(), VALUES),
    'algo': st.sampled_from(ALGOS),
    'namespaces': st.one_of(st.just([]), st.lists(st.sampled_from(['/quad_0', '/a/b', 'q', ''])),
                            VALUES),
}
TRAIN_MAPPINGS = mapping_of(TrainConfig, TRAIN_SECTIONS)


def dump(data) -> str:
    return yaml.safe_dump(data, allow_unicode=True)


def writes(path: Path, text) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding='utf-8', errors='surrogatepass')
    return path


# -- 1. the training YAML --------------------------------------------------------------------

def canon(value):
    """A value compared as YAML says it: NaN equal to NaN, mappings in any key order."""
    if isinstance(value, dict):
        return sorted((repr(k), canon(v)) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return [canon(v) for v in value]
    return 'nan' if isinstance(value, float) and math.isnan(value) else (type(value), value)


def same_config(a, b) -> bool:
    """Equal as YAML says them (NaN equals NaN there)."""
    return dump(dataclasses.asdict(a)) == dump(dataclasses.asdict(b))


@profile(150)
@example({'task': None})                                  # a section that is no mapping
@example({'\r': None})                                    # a key with a line break
@example({'sim': {'pyb_freq_hz': 10**400, 'ctrl_freq_hz': 10**400},
          'disturbance': {'models': ['sine']}})
@given(TRAIN_MAPPINGS)
def test_a_training_mapping_is_a_config_or_one_line(values):
    cfg = outcome(lambda: from_mapping(TrainConfig, values))
    if isinstance(cfg, TrainConfig):
        cfg.configs()  # its sections build too


@profile(150)
@example({'init_from': '1e5'})
@given(TRAIN_MAPPINGS)
def test_a_training_yaml_is_a_config_or_one_line_and_a_config_round_trips(tmp_path_factory,
                                                                          values):
    path = writes(tmp_path_factory.mktemp('train') / 'train.yaml', dump(values))
    outcome(lambda: load_train_config(path), what='the YAML: ')
    try:
        cfg = from_mapping(TrainConfig, values)
    except ConfigError:
        return
    # What a run stores as config.yaml and --resume reads back. (yaml.safe_dump, what
    # training.py writes it with, writes the string '1e5' plain: it reads back as a number.)
    path.write_text(dump_yaml(dataclasses.asdict(cfg)))
    again = load_train_config(path)
    assert same_config(again, cfg), (dataclasses.asdict(cfg), dataclasses.asdict(again))


@profile(150)
@given(st.one_of(
    one_field_of(TrainConfig),
    st.sampled_from(['task', 'sim', 'reward']).flatmap(lambda section: st.tuples(
        st.just(section), one_field_of({'task': HoverTaskConfig, 'sim': SimConfig,
                                        'reward': RewardConfig}[section]))),
))
def test_one_bad_training_value_is_named(item):
    key, value = item
    if isinstance(value, tuple):  # a key of a section
        values, name = {key: {value[0]: value[1]}}, f'{value[0]}'
    else:
        values, name = {key: value}, key
    outcome(lambda: from_mapping(TrainConfig, values), name)


@profile(100)
@example({'eval_seeds': 5})
@example({'hyperparameters': [1]})
@example({'disturbance': 'sine'})
@given(mapping_of(TrainConfig, TRAIN_SECTIONS, unknown=False))
def test_a_training_config_made_in_python_validates_or_one_line(values):
    # TrainConfig(...) as the Python API makes it (no from_mapping to check types first).
    outcome(lambda: TrainConfig(**values).validate())


YAML_TEXTS = st.one_of(
    st.binary(max_size=64),
    TEXT,
    st.text(st.sampled_from('abc:-[]{},\'"!&*#?|>%@` \n\t0123456789.e'), max_size=40),
    VALUES.map(dump),                                             # lists, scalars, mappings
    st.builds(lambda k, a, b: f'{k}: {a}\n{k}: {b}\n', st.sampled_from(['algo', 'seed', 'task']),
              st.sampled_from(['ppo', '1', '{}', 'x']), st.sampled_from(['sac', '-1', '[]'])),
    st.sampled_from([
        '', '---\n...\n', '- ppo\n- sac\n', '42', 'null', '~', '"text"', '!!binary aGk=',
        'seed: !!python/object/apply:os.getcwd []', 'task: !!set {a, b}', 'seed: 2001-12-14',
        'a: &a [*a]', 'sim: !!binary "?"', 'seed: !!int "x"', 'n_envs: !!float x',
        'seed: ' + '9' * 5000, 'task: {mass: ' + '[' * 200 + ']' * 200 + '}',
        'sim: {initial_position_m: [0, 0, 1' + '0' * 400 + ']}',
        'sim: {mass_kg: 1' + '0' * 400 + '}',
        'reward: {seed: 1' + '0' * 30 + '}', '\ufeffalgo: ppo', 'algo: ppo\x00',
    ]),
)


@profile(200)
@example(text=b'\xff\xfe\x00')                                  # not UTF-8
@example(text='seed: ' + '9' * 5000)                            # past int()'s digit limit
@example(text='sim: {mass_kg: 1' + '0' * 400 + '}')             # an int no float holds
@example(text='sim: {initial_position_m: [0, 0, 1' + '0' * 400 + ']}')
@example(text='task: ' + '[' * 1000 + ']' * 1000)              # RecursionError in PyYAML
@example(text='task: 5')                                       # a section that is no mapping
@example(text='hyperparameters: [1]')
@example(text='disturbance: true')
@given(text=YAML_TEXTS)
def test_any_training_yaml_text_is_a_config_or_one_line(tmp_path_factory, text):
    path = writes(tmp_path_factory.mktemp('text') / 'train.yaml', text)
    outcome(lambda: load_train_config(path))


NESTED = st.dictionaries(WORDS, st.recursive(
    st.one_of(SCALARS, st.dictionaries(WORDS, SCALARS, max_size=2)),
    lambda inner: st.dictionaries(WORDS, inner, max_size=3), max_leaves=10), max_size=4)


@profile(100)
@given(NESTED, NESTED)
def test_merge_is_overrides_over_base_key_by_key(base, overrides):
    before = dump(base)
    out = merge(base, overrides)
    assert dump(base) == before  # base is not changed
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            assert out[key] == merge(base[key], value)
        else:
            assert dump({'k': out[key]}) == dump({'k': value})
    for key in base.keys() - overrides.keys():
        assert dump({'k': out[key]}) == dump({'k': base[key]})


VALID_ISH_TRAIN = mapping_of(TrainConfig, dict(
    TRAIN_SECTIONS, task=mapping_of(HoverTaskConfig, unknown=False),
    sim=mapping_of(SimConfig, unknown=False), reward=mapping_of(RewardConfig, unknown=False),
    hyperparameters=st.just({}), disturbance=st.just({}),
    namespaces=st.just([]), fleet_size=st.just(0)), unknown=False)


@profile(120)
@example({'init_from': '1e5'})  # yaml.safe_dump writes it plain: it read back as 100000.0
@given(VALID_ISH_TRAIN)
def test_a_valid_training_config_round_trips_through_its_yaml(tmp_path_factory, values):
    try:
        cfg = from_mapping(TrainConfig, values)
    except ConfigError as exc:
        one_line(exc)
        event('ConfigError')
        return
    event('valid: round-tripped')
    # What a run stores as config.yaml and --resume reads back (dump_yaml, not
    # yaml.safe_dump: that writes the string '1e5' plain, and it reads back as a number).
    path = tmp_path_factory.mktemp('round') / 'config.yaml'
    path.write_text(dump_yaml(dataclasses.asdict(cfg)))
    again = load_train_config(path)
    assert same_config(again, cfg), (dataclasses.asdict(cfg), dataclasses.asdict(again))


# -- 2. the experiment YAML ------------------------------------------------------------------

SMALL_TRAIN = st.one_of(
    st.fixed_dictionaries({}, optional={
        'algo': st.one_of(st.sampled_from(ALGOS), WORDS), 'n_envs': plausible(1),
        'graph': st.sampled_from(['in-process', 'composed', 'cloud']),
        'reward': st.one_of(st.fixed_dictionaries({}, optional={
            'mode': st.sampled_from(['env', 'frozen', 'best']), 'seed': plausible(0)}), VALUES),
        'hyperparameters': st.one_of(HYPERPARAMETERS, st.just({})),
        'seed': plausible(0), 'bogus': VALUES}),
    VALUES)
AXIS_NAMES = st.one_of(st.sampled_from(['reward', 'lr', 'algo']), WORDS, st.integers(0, 2))
LEVEL_NAMES = st.one_of(st.sampled_from(['a', 'b', 'low-1', 'high_2']), WORDS, TEXT)
LEVELS = st.one_of(mapping_of(Level, {
    'name': LEVEL_NAMES, 'train': SMALL_TRAIN,
    'base': st.sampled_from(['', 'train_sac.yaml', 'train_a2c.yaml', 'missing.yaml',
                             'experiments', '../setup.py', 'train_hover'])}), VALUES)
# Seeds and evaluation episodes mostly small (every run's config is checked at load), some
# huge: a plan of 2**63 seeds would never end.
COUNTS = st.one_of(st.integers(-1, 3), st.integers(-1, 3), INTS)
BUDGETS = st.one_of(mapping_of(Budget, {'steps': plausible(256), 'seeds': COUNTS,
                                        'eval_episodes': COUNTS, 'train': SMALL_TRAIN}), VALUES)
BUDGET_NAMES = st.one_of(st.sampled_from(['tiny', 'reduced']), WORDS, st.integers(0, 2))


def experiment_mappings():
    axes = st.dictionaries(AXIS_NAMES, st.one_of(st.lists(LEVELS, max_size=3),
                                                 st.lists(LEVELS, max_size=3), VALUES),
                           max_size=2)
    contrast = mapping_of(Contrast, {
        'a': st.dictionaries(AXIS_NAMES, LEVEL_NAMES, max_size=2),
        'b': st.dictionaries(AXIS_NAMES, LEVEL_NAMES, max_size=2),
        'condition': st.one_of(st.sampled_from(['none', 'wind']), WORDS)})
    return mapping_of(ExperimentConfig, {
        'name': st.one_of(st.sampled_from(['study', 'fig_1']), WORDS, TEXT),
        'base': st.sampled_from(['train_hover.yaml', 'train_sac.yaml', 'missing.yaml', '']),
        'train': SMALL_TRAIN, 'axes': st.one_of(axes, axes, VALUES),
        'evaluations': st.one_of(st.dictionaries(
            st.one_of(st.sampled_from(['none', 'wind']), WORDS, st.integers(0, 2)),
            st.one_of(st.just({}), disturbance_parameters(), VALUES), max_size=2), VALUES),
        'budgets': st.one_of(st.dictionaries(BUDGET_NAMES, BUDGETS, max_size=2), VALUES),
        'default_budget': BUDGET_NAMES,
        'figure_by': st.one_of(st.just(''), AXIS_NAMES),
        'contrasts': st.one_of(st.lists(st.one_of(contrast, VALUES), max_size=2), VALUES),
        'attention_seed': st.sampled_from(['fixed', 'run', 'sometimes']),
    })


def _cheap(study: dict) -> dict:
    """A shipped study at its tiny budget alone (each run's config is checked at load)."""
    tiny = {'tiny': study['budgets']['tiny']} if 'tiny' in study.get('budgets', {}) else {}
    return dict(study, budgets=tiny, default_budget='tiny') if tiny else study


SHIPPED = {p.stem: _cheap(yaml.safe_load(p.read_text()))
           for p in sorted((config_dir() / 'experiments').glob('*.yaml'))}


def mutated_shipped():
    """A shipped study with one top-level key, or one key of one budget, replaced."""
    def mutate(name, key, value, budget_key):
        data = dict(SHIPPED[name])
        if budget_key is not None and isinstance(data.get('budgets'), dict):
            budget = sorted(data['budgets'])[0]
            data['budgets'] = dict(data['budgets'],
                                   **{budget: dict(data['budgets'][budget],
                                                   **{budget_key: value})})
        else:
            data[key] = value
        return data
    return st.builds(mutate, st.sampled_from(sorted(SHIPPED)),
                     st.sampled_from([f.name for f in dataclasses.fields(ExperimentConfig)]),
                     st.one_of(VALUES, COUNTS),
                     st.one_of(st.none(), st.sampled_from(['seeds', 'eval_episodes',
                                                           'steps', 'train'])))


@profile(100)
@example({'name': 'x', 'axes': {'a': ['low']}, 'budgets': {'b': {}}, 'default_budget': 'b'})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': 5, 'default_budget': 'b'})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': {'b': None},
          'default_budget': 'b'})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': {'b': {}},
          'default_budget': 'b', 'evaluations': {1: {}}})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': {1: {}},
          'default_budget': 'b'})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': {'b': {'seeds': 2**63 - 1}},
          'default_budget': 'b'})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': {'b': {}},
          'default_budget': 'b', 'evaluations': {'none': 5}})
@example({'name': 'x', 'axes': {'a': [{'name': 'l'}]}, 'budgets': {'b': {}},
          'default_budget': 'b', 'attention_seed': 'run', 'train': {'reward': [1]}})
@given(st.one_of(experiment_mappings(), mutated_shipped(),
                 st.sampled_from(sorted(SHIPPED)).map(SHIPPED.get)))
def test_an_experiment_yaml_is_a_plan_or_one_line(tmp_path_factory, values):
    folder = tmp_path_factory.mktemp('experiment')
    path = writes(folder / 'study.yaml', dump(values))
    exp = outcome(lambda: load_experiment(path), what='load_experiment: ')
    if isinstance(exp, ExperimentConfig):
        for budget in list(exp.budgets) + ['no-such-budget']:
            runs = outcome(lambda: plan(exp, budget, folder / 'out'), what='plan: ')
            if not isinstance(runs, ConfigError):
                assert all(isinstance(run.cfg, TrainConfig) for run in runs)
        assert not (folder / 'out').exists()  # planning writes nothing


# -- 3. ROS parameter files ------------------------------------------------------------------

NODE = '/ns/simulator'
# Section keys and whether rcl applies them to NODE.
SECTION_KEYS = {'/**': True, '/**/simulator': True, '/ns/simulator': True, 'ns/simulator': True,
                '/*/simulator': True, '/ns/*': True, '/**/ns/simulator': True,
                'simulator': False, '/simulator': False, '/other/simulator': False,
                '/ns/controller': False, '/**/controller': False, '/ns/simulator/x': False,
                '/ns/sim*': False, '/n.s/simulator': False, '/*': False}
SIM_CLASSES = (SimConfig, SimulatorNodeConfig)


def applies(key) -> bool | None:
    """Whether rcl applies the section ``key`` to NODE (None: a wildcard not in the table)."""
    if key in SECTION_KEYS:
        return SECTION_KEYS[key]
    key = str(key)  # a name without wildcards: its full name is NODE or not
    return None if '*' in key else '/' + key.lstrip('/') == NODE


def parameter_files():
    params = st.one_of(mapping_of(SimConfig), mapping_of(SimulatorNodeConfig), VALUES)
    section = st.one_of(st.fixed_dictionaries({'ros__parameters': params}),
                        st.fixed_dictionaries({'ros__parameters': params, 'other': VALUES}),
                        VALUES)
    known = st.sampled_from(sorted(SECTION_KEYS))
    keys = st.one_of(known, known, known, known, WORDS, TEXT, st.integers(-1, 1))
    return st.dictionaries(keys, section, max_size=4)


@profile(100)
@example({'/**': {'ros__parameters': {'drag': '1e5'}}})
@example({'simulator': {'ros__parameters': {'mass_kg': 0.5}}})  # /simulator only
@example({'/ns/simulator': {'ros__parameters': None}})
@example({'/**': {'ros__parameters': {'\n': 1}}})
@example({'/**': {'ros__parameters': {'mass_kg': 10**400}}})
@example({'/**/ns/simulator': {'ros__parameters': {'pyb_freq_hz': 240}},  # written after '/**'
          '/**': {'ros__parameters': {'pyb_freq_hz': 0}}})
@given(parameter_files())
def test_a_parameter_file_is_parameters_or_one_line(tmp_path_factory, data):
    # dump_yaml: yaml.safe_dump writes the string '1e5' plain, which rcl reads as a number
    path = writes(tmp_path_factory.mktemp('params') / 'simulator.yaml', dump_yaml(data))
    values = outcome(lambda: load_ros_yaml(path, NODE), what='load_ros_yaml: ')
    if isinstance(values, ConfigError):
        return
    # rcl's matching: every section that applies, later in the file over earlier (the file's
    # order: the dump sorts the keys where it can).
    expected = {}
    for key in yaml.safe_load(path.read_text()):
        section = data[key]
        if isinstance(section, dict) and applies(key):
            params = section.get('ros__parameters', {})
            expected = merge(expected, params if isinstance(params, dict) else {})
    note(f'expected {expected!r}')
    if all(applies(k) is not None or not isinstance(s, dict) for k, s in data.items()):
        assert canon(values) == canon(expected)
    outcome(lambda: split_params(values, SIM_CLASSES, 'simulator'), what='split_params: ')


@profile(150)
@given(st.sampled_from([SIM_CLASSES, (PidConfig, EpisodeConfig)]).flatmap(
    lambda classes: st.tuples(st.just(classes), st.one_of(*(one_field_of(c) for c in classes)))))
def test_one_bad_node_parameter_is_named(item):
    classes, (key, value) = item
    outcome(lambda: split_params({key: value}, classes, 'node'), key)


# -- 4. disturbance parameters ---------------------------------------------------------------

@profile(200)
@example({'models': ['sine'], 'sine': {'model': ['sine']}})       # an unhashable model name
@example({'models': ['gust'], 'gust': {'model': {'a': 1}}})
@example({'models': [], 'unused': {'model': []}})
@example({'models': ['arma_wind'], 'arma_wind': {'p': 1, 'ar': [10**400]}})
@example({'models': ['sine'], 'sine': {'amplitude_n': 10**400}})
@example({'1': 5, 1: {'a': 1}})
@given(disturbance_parameters())
def test_disturbance_parameters_are_a_disturbance_or_one_line(params):
    built = outcome(lambda: build_disturbance(parse_ros_parameters(params)[1], 1.0 / 30))
    if isinstance(built, ConfigError):
        return
    built.reset(0)
    for k in range(3):  # what validates flies: finite force and wind
        force, wind = built.step(k / 30)
        assert all(math.isfinite(v) for v in [*force, *wind]), (force, wind)


@profile(150)
@example(('arma_wind', ('correlation_time_s', 1.0e16)))  # chi1 = exp(-dt / tau) rounds to 1
@example(('arma_wind', ('ar', [False])))                  # a bool is no coefficient
@example(('arma_wind', ('ar', {'': False, '.nan': 0})))   # '' a value, then a section
@given(st.sampled_from(sorted(MODELS)).flatmap(
    lambda model: st.tuples(st.just(model), one_field_of(MODELS[model].config_class))))
def test_one_bad_disturbance_parameter_is_named(item):
    model, (key, value) = item
    assume('.' not in key)  # a dotted name is a section's key
    error = outcome(lambda: build_disturbance(parse_ros_parameters(
        {'models': [model], model: {key: value}})[1]))
    if isinstance(error, ConfigError):  # the key, or another that it constrains ('p=2')
        message = str(error)
        assert f'{model}.{key}'.translate(ESCAPED) in message or f' {key}=' in message, message


# -- 5. parameter values over set_parameters -------------------------------------------------

def ros_values():
    """What a ROS parameter can hold: bool, int64, double (NaN, inf), string, arrays of one
    of them, and NOT_SET (None)."""
    int64 = st.integers(-2**63, 2**63 - 1)
    scalar = st.one_of(st.booleans(), st.integers(-3, 300), int64, FLOATS, WORDS, TEXT)
    arrays = st.one_of(*(st.lists(s, min_size=1, max_size=4)
                         for s in (st.booleans(), int64, FLOATS, WORDS)))
    return st.one_of(scalar, scalar, arrays, st.none())


def parameter_changes(classes):
    names = sorted({f.name for cls in classes for f in dataclasses.fields(cls)})
    typed = {f.name: plausible(getattr(cls(), f.name)) for cls in classes
             for f in dataclasses.fields(cls)}
    return st.dictionaries(st.sampled_from(names).flatmap(lambda n: st.just(n)), st.none(),
                           min_size=1, max_size=3).flatmap(lambda keys: st.fixed_dictionaries(
                               {k: st.one_of(typed[k].filter(representable), ros_values())
                                for k in keys}))


def representable(value) -> bool:
    from rclpy.parameter import Parameter
    try:
        Parameter('p', value=value)
    except (TypeError, ValueError):
        return False
    return not isinstance(value, int) or -2**63 <= value < 2**63


@profile(100)
@example({'pyb_freq_hz': 0})        # outside the declared range: rclpy's own refusal
@example({'mass_kg': NAN})
@example({'ctrl_freq_hz': 7})       # valid alone, not with pyb_freq_hz=240
@example({'initial_position_m': []})
@given(parameter_changes((SimConfig, PidConfig)))
def test_validation_of_a_parameter_change_is_one_line(changes):
    # What runtime_parameters' callback does with a change: every touched config rebuilt from
    # the node's current values (here the defaults) with the given ones over them.
    for cls in (SimConfig, PidConfig):
        touched = {k: v for k, v in changes.items() if k in cls.__dataclass_fields__}
        if touched:
            outcome(lambda: from_mapping(cls, dict(dataclasses.asdict(cls()), **touched),
                                         where='node'))


def test_set_parameters_on_a_node_accepts_or_refuses_in_one_line(rclpy_context):
    from rclpy.parameter import Parameter
    from quad_rl.ros.params import ConfigNode, _plain, declare_config, runtime_parameters

    node = ConfigNode('properties', context=rclpy_context)
    applied, seen = {}, Counter()

    def snapshot(names):
        return {n: dump(_plain(node.get_parameter(n).value)) for n in names}
    try:
        declare_config(node, SimConfig)
        declare_config(node, PidConfig)
        runtime_parameters(node, (SimConfig, PidConfig), applied.update)

        @profile(60)
        @example(changes={'pyb_freq_hz': 0}, atomically=False)   # rclpy's range check
        @example(changes={'ctrl_freq_hz': 7}, atomically=True)   # 240 Hz is no multiple of 7
        @example(changes={'mass_kg': NAN, 'kf': 1.0}, atomically=True)
        @example(changes={'mass_kg': NAN, 'kf': 1.0}, atomically=False)
        @given(changes=parameter_changes((SimConfig, PidConfig)), atomically=st.booleans())
        def prop(changes, atomically):
            seen['cases'] += 1
            before, state = snapshot(changes), dict(applied)
            params = [Parameter(name, value=value) for name, value in changes.items()]
            if atomically:
                results = [node.set_parameters_atomically(params)] * len(params)
            else:
                results = node.set_parameters(params)
            for name, result in zip(changes, results):
                seen['accepted' if result.successful else 'refused'] += 1
                if not result.successful:
                    one_line(Exception(result.reason))
                    # a refused change leaves the parameter as it was
                    assert snapshot([name]) == {name: before[name]}, (name, result.reason)
            if not any(r.successful for r in results):
                assert applied == state  # and applies nothing
            for cfg in applied.values():  # what was applied validates
                cfg.validate()
            # Back to the defaults, which always validate, for the next example.
            defaults = [Parameter(f.name, value=getattr(cls(), f.name))
                        for cls in (SimConfig, PidConfig) for f in dataclasses.fields(cls)
                        if f.name in changes]
            assert node.set_parameters_atomically(defaults).successful
            applied.clear()
        prop()
    finally:
        node.destroy_node()
    # A nested property's statistics are not in --hypothesis-show-statistics: say them.
    print(f'set_parameters property: {dict(seen)}')
    assert seen['cases'] >= 60 and seen['accepted'] and seen['refused']


# -- 6. bag files ----------------------------------------------------------------------------

MCAP_MAGIC = b'\x89MCAP0\r\n'
CHUNK_OPCODE = 0x06
STATES = 12


def write_flight_bag(path: Path, compression: str) -> dict[str, list[bytes]]:
    """A small bag of two episodes of /q (odom, rotor_speed and the episode records) in about
    ten chunks; returns what was written, per topic in order."""
    import json
    import numpy as np
    from quad_rl.bags.topics import typestore
    from quad_rl.bags.writer import BagWriter
    store = typestore()
    T = store.types
    written: dict[str, list[bytes]] = {}

    def stamp(k):
        ns = k * 10**9 // 30
        return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id='world'), ns
    topics = {'/q/episode': 'std_msgs/msg/String', '/q/odom': 'nav_msgs/msg/Odometry',
              '/q/rotor_speed': 'sensor_msgs/msg/JointState'}
    vector = T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
    with BagWriter(path, compression, chunk_bytes=3000) as writer:
        for topic, msgtype in topics.items():
            writer.add_topic(topic, msgtype)

        def put(topic, ns, msg):
            data = bytes(store.serialize_cdr(msg, topics[topic]))
            writer.write(topic, ns, data)
            written.setdefault(topic, []).append(data)
        for episode in range(2):
            for k in range(STATES):
                head, ns = stamp(episode * STATES + k)
                if k == 0:
                    put('/q/episode', ns, T['std_msgs/msg/String'](data=json.dumps(
                        {'episode': episode, 'seed': episode, 'position_m': [0, 0, 0.1],
                         'start_stamp_ns': ns})))
                put('/q/odom', ns, T['nav_msgs/msg/Odometry'](
                    header=head, child_frame_id='q/base_link',
                    pose=T['geometry_msgs/msg/PoseWithCovariance'](
                        pose=T['geometry_msgs/msg/Pose'](
                            position=T['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=k / STATES),
                            orientation=T['geometry_msgs/msg/Quaternion'](x=0, y=0, z=0, w=1)),
                        covariance=np.zeros(36)),
                    twist=T['geometry_msgs/msg/TwistWithCovariance'](
                        twist=T['geometry_msgs/msg/Twist'](linear=vector, angular=vector),
                        covariance=np.zeros(36))))
                put('/q/rotor_speed', ns, T['sensor_msgs/msg/JointState'](
                    header=head, name=[f'rotor_{i}' for i in range(4)],
                    position=np.zeros(0), velocity=np.full(4, 2000.0), effort=np.zeros(0)))
    return written


def record_offsets(data: bytes) -> list[tuple[int, int]]:
    """(offset, opcode) of each record of an MCAP file, after its magic."""
    out, offset = [], len(MCAP_MAGIC)
    while offset + 9 <= len(data) - len(MCAP_MAGIC):
        opcode, length = struct.unpack_from('<BQ', data, offset)
        out.append((offset, opcode))
        offset += 9 + length
    return out


@dataclasses.dataclass
class Written:
    folder: Path
    messages: dict       # topic -> [raw CDR], in order
    data: bytes          # the MCAP file
    records: list        # (offset, opcode)

    def chunk_bounds(self) -> list[tuple[int, int]]:
        """(start, end) of each chunk record."""
        ends = [o for o, _ in self.records[1:]] + [len(self.data)]
        return [(o, end) for (o, op), end in zip(self.records, ends) if op == CHUNK_OPCODE]


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, Written]:
    """The written bag, uncompressed and zstd."""
    out = {}
    for compression in ('none', 'zstd'):
        folder = tmp_path_factory.mktemp('bags') / f'bag_{compression}'
        messages = write_flight_bag(folder, compression)
        data = (folder / f'{folder.name}_0.mcap').read_bytes()
        out[compression] = Written(folder, messages, data, record_offsets(data))
        assert len(out[compression].chunk_bounds()) >= 5
    return out


def damaged_copy(bag: Written, where: Path, how: str, at: int, bit: int = 0,
                 keep_metadata: bool = True) -> Path:
    """A copy of a bag whose MCAP file is cut at byte ``at`` or has bit ``bit`` of byte
    ``at`` flipped; without metadata.yaml, as a writer that died leaves it."""
    copy = where / bag.folder.name
    shutil.copytree(bag.folder, copy)
    mcap = copy / f'{bag.folder.name}_0.mcap'
    if how == 'cut':
        mcap.write_bytes(bag.data[:at])
    else:
        damaged = bytearray(bag.data)
        damaged[at % len(damaged)] ^= 1 << bit
        mcap.write_bytes(bytes(damaged))
    if not keep_metadata:
        (copy / 'metadata.yaml').unlink()
    return copy


def read_bag(path: Path, info: bool = True):
    """(info text, {topic: [raw messages]}) through ``quad-rl info``'s function and the
    reader, or the BagError (one line naming the folder: the bag, or the folder of the .mcap
    file given)."""
    from quad_rl.bags.info import bag_info
    from quad_rl.bags.reader import Bag
    from quad_rl.bags.topics import BagError
    folder = path if path.is_dir() else path.parent
    try:
        text = bag_info(path) if info else ''
        read: dict[str, list[bytes]] = {}
        with Bag(path) as bag:
            for topic, msgtype, _, data in bag.messages():
                bag.decode(data, msgtype)
                read.setdefault(topic, []).append(bytes(data))
    except BagError as exc:
        one_line(exc, folder)
        event('BagError')
        return exc
    event('read')
    return text, read


def assert_prefix(read: dict, written: dict) -> None:
    """What was read of each topic is what was written, up to some message."""
    for topic, messages in read.items():
        assert messages == written[topic][:len(messages)], topic


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_a_bag_cut_at_each_chunk_boundary_reads_its_complete_chunks(bags, tmp_path,
                                                                    compression):
    bag = bags[compression]
    counts = []
    for i, (start, end) in enumerate(bag.chunk_bounds()):
        for at, keep in ((start, True), (end, True), (start, False), (end, False)):
            copy = damaged_copy(bag, tmp_path / f'{i}_{at}_{keep}', 'cut', at,
                                keep_metadata=keep)
            result = read_bag(copy, info=not keep)
            if keep:  # metadata.yaml, and the summary it promises is gone: one line
                assert isinstance(result, Exception), at
                continue
            assert not isinstance(result, Exception), (at, result)
            assert_prefix(result[1], bag.messages)  # a writer that died: its whole chunks
            counts.append(sum(map(len, result[1].values())))
            assert 'Episodes:' in result[0]
    # the cut at a chunk's end keeps that chunk, the one at its start does not
    assert all(a < b for a, b in zip(counts[0::2], counts[1::2])), counts
    assert counts == sorted(counts) and counts[-1] == sum(map(len, bag.messages.values()))


def damage_cases():
    """(compression, 'cut' or 'flip', record index, shift from it or byte, bit, keep
    metadata.yaml): cuts and flips anywhere and at and near record boundaries."""
    compression = st.sampled_from(['none', 'zstd'])
    return st.one_of(
        st.tuples(compression, st.sampled_from(['cut', 'flip']), st.none(),
                  st.integers(0, 2**16), st.integers(0, 7), st.booleans()),
        st.tuples(compression, st.sampled_from(['cut', 'flip']), st.integers(0, 100),
                  st.sampled_from([0, 1, 8, 9, 12, -1]), st.integers(0, 7), st.booleans()))


def damage(bags, where: Path, case) -> tuple[Path, Written, str]:
    compression, how, record, at, bit, keep = case
    bag = bags[compression]
    if record is not None:
        at += bag.records[record % len(bag.records)][0]
    at = max(0, min(at, len(bag.data) - 1))
    note(f'{how} at byte {at} of {len(bag.data)} (bit {bit}), metadata.yaml {keep}')
    return damaged_copy(bag, where, how, at, bit, keep), bag, how


@profile(50)
# Flips that the repair of a bag without metadata.yaml raised on, out of Bag() as tracebacks:
@example(case=('zstd', 'flip', 1, 8, 7, False))     # a chunk's length: RecordLengthLimitExceeded
@example(case=('zstd', 'flip', 1, 100, 3, False))   # in its compressed records: ZstdError
@example(case=('none', 'flip', 1, 60, 3, False))    # in a schema's name: UnicodeDecodeError
@given(case=damage_cases())
def test_a_cut_or_flipped_bag_reads_as_a_prefix_or_one_line(bags, tmp_path_factory, case):
    copy, bag, how = damage(bags, tmp_path_factory.mktemp('damaged'), case)
    result = read_bag(copy)
    if not isinstance(result, Exception):
        if how == 'cut':
            assert_prefix(result[1], bag.messages)
        else:  # a flipped bit in a message's bytes may read as another value: never more
            assert all(len(m) <= len(bag.messages[t]) for t, m in result[1].items())
    assert not list(copy.glob('.*'))  # no scratch file of a repair left in the bag


def foreign_mcaps():
    """MCAP files of other writers: other topics, schema encodings, message encodings, no
    schema, bytes that are no CDR; alone or beside this bag's metadata.yaml."""
    schema = st.one_of(st.none(), st.tuples(
        st.sampled_from(['nav_msgs/msg/Odometry', 'std_msgs/msg/String', 'foo_msgs/msg/Bar',
                         '']),
        st.sampled_from(['ros2msg', 'jsonschema', 'protobuf', '']),
        st.one_of(st.sampled_from([b'', b'string data\n', b'{"type": "object"}']),
                  st.binary(max_size=20))))
    channel = st.tuples(
        st.sampled_from(['/q/odom', '/q/episode', '/q/rotor_speed', '/x', '', 'odom']),
        st.sampled_from(['cdr', 'json', '']), schema,
        st.lists(st.binary(max_size=40), max_size=3))
    return st.tuples(st.lists(channel, min_size=0, max_size=3), st.booleans(),
                     st.sampled_from(['zstd', 'none']))


def write_foreign(folder: Path, name: str, channels, compression: str) -> None:
    from mcap.writer import CompressionType, Writer
    with open(folder / name, 'wb') as f:
        writer = Writer(f, compression=getattr(CompressionType, compression.upper()))
        writer.start(profile='other')
        for k, (topic, encoding, schema, messages) in enumerate(channels):
            schema_id = 0 if schema is None else writer.register_schema(*schema)
            channel_id = writer.register_channel(topic, encoding, schema_id)
            for i, data in enumerate(messages):
                writer.add_message(channel_id, log_time=10 * i + k, data=data,
                                   publish_time=10 * i + k)
        writer.finish()


@profile(60)
@example(spec=([('/q/odom', 'cdr', None, [b'x'])], False, 'zstd'))  # no schema, no metadata
@example(spec=([('/q/odom', 'cdr', ('foo_msgs/msg/Bar', 'ros2msg', b'int32 x'), [b'\0' * 8])],
               False, 'none'))
@example(spec=([('/q/odom', 'cdr', ('nav_msgs/msg/Odometry', 'ros2msg', b''), [b'ab'])],
               True, 'zstd'))
@given(spec=foreign_mcaps())
def test_a_foreign_mcap_is_read_or_one_line(bags, tmp_path_factory, spec):
    channels, beside_metadata, compression = spec
    folder = tmp_path_factory.mktemp('foreign') / 'bag_none'
    folder.mkdir()
    if beside_metadata:  # this bag's metadata.yaml, naming a file of other content
        shutil.copy(bags['none'].folder / 'metadata.yaml', folder)
    write_foreign(folder, 'bag_none_0.mcap', channels, compression)
    read_bag(folder)
    read_bag(folder / 'bag_none_0.mcap')  # the file given, not its folder
    assert not list(folder.glob('.*'))


NOT_BAGS = {
    'empty file': lambda d: (d / 'bag_0.mcap').write_bytes(b''),
    'magic only': lambda d: (d / 'bag_0.mcap').write_bytes(MCAP_MAGIC),
    'text file': lambda d: (d / 'bag_0.mcap').write_text('not an mcap file at all'),
    'empty folder': lambda d: None,
    'other files': lambda d: (d / 'notes.txt').write_text('x'),
    'empty metadata': lambda d: (d / 'metadata.yaml').write_text(''),
    'metadata not yaml': lambda d: (d / 'metadata.yaml').write_text('hello: [world\n'),
    'metadata a list': lambda d: (d / 'metadata.yaml').write_text('- 1\n'),
    'metadata, no mcap': lambda d: (d / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information: {version: 9, storage_identifier: mcap, '
        'relative_file_paths: [bag_0.mcap]}\n'),
    'a folder for the mcap': lambda d: (d / 'bag_0.mcap').mkdir(),
}


@pytest.mark.parametrize('kind', sorted(NOT_BAGS))
def test_a_folder_that_is_no_bag_is_one_line(tmp_path, kind):
    folder = tmp_path / 'bag'
    folder.mkdir()
    NOT_BAGS[kind](folder)
    result = read_bag(folder)
    assert isinstance(result, Exception) or not result[1], result


def report_of(bag: Path, out: Path):
    """``quad-rl report``'s function: its files, or the BagError; either way no partial
    file in ``out`` (each whole or absent), and on an error nothing at all."""
    from quad_rl.bags.topics import BagError
    from quad_rl.analysis.report import write_report
    try:
        result = write_report(bag, out, episode_figures=0)
    except BagError as exc:
        one_line(exc, bag if bag.is_dir() else bag.parent)
        assert not out.exists() or not any(out.iterdir()), list(out.iterdir())
        event('BagError')
        return exc
    event('report')
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in result['files'])
    assert all(p.stat().st_size for p in result['files'])
    return result


@profile(4)
@example(case=('zstd', 'flip', 1, 8, 7, False))
@example(case=('none', 'cut', None, 2**16, 0, True))     # undamaged: a whole report
@given(case=damage_cases())
def test_the_report_of_a_damaged_bag_is_whole_or_absent(bags, tmp_path_factory, case):
    where = tmp_path_factory.mktemp('report')
    copy, _, _ = damage(bags, where, case)
    report_of(copy, where / 'out')


@pytest.mark.parametrize('command', ['info', 'report'])
def test_the_cli_says_a_damaged_bag_in_one_line_with_status_2(bags, tmp_path, command):
    import os
    import subprocess
    from quad_rl.ros.graph import node_executable
    cases = {'flipped': ('zstd', 'flip', 1, 8, 7, False),   # no metadata.yaml: repaired
             'cut': ('none', 'cut', None, 20000, 0, True)}  # with it: rosbags reads it
    for name, case in cases.items():
        copy, _, _ = damage(bags, tmp_path / name, case)
        out = tmp_path / name / 'out'
        proc = subprocess.run(
            [str(node_executable('quad-rl')), command, str(copy)]
            + (['--out', str(out)] if command == 'report' else []),
            capture_output=True, text=True, timeout=120, env=dict(os.environ))
        lines = proc.stderr.strip().splitlines()
        if proc.returncode == 0:  # repaired: what came before the damage reads
            assert name == 'flipped' and 'Traceback' not in proc.stderr, proc.stderr
            continue
        assert proc.returncode == 2, proc.stderr
        assert len(lines) == 1 and str(copy) in lines[0], proc.stderr
        assert not out.exists()
