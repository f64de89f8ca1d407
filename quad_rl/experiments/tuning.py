"""Tuning alike: an equal-budget hyperparameter search per reward variant (``quad-rl tune``).

config/tuning/<name>.yaml names a base recipe, the reward variants, one search space for all,
the trials per variant and the steps per trial, the starts the objective is measured on (the
tuning starts, which no study reports on) and the fresh starts a tuned recipe's final
evaluation is kept for. Optuna's TPE sampler, seeded, with one study per variant in
``<out>/<variant>/study.db``; no pruning (every trial trains the same steps). The variants
advance round-robin: trial i of every variant starts before trial i+1 of any, so wherever the
search stops every variant has had as many trials as any other, +-1.

Each trial is a run of the experiment runner's kind: a folder with its job.json
(``<out>/<variant>/trials/trial_<i>``), trained and evaluated by a child process (``quad-rl
experiment --job``) on a ROS domain of its own. Ctrl-C or SIGTERM stops it at a checkpoint;
the same command resumes: a trial left RUNNING by an interrupted search (or one that failed)
is marked FAIL and its parameters are enqueued again, so the same trial (same parameters,
training seed and folder) is redone, from its checkpoint.

Outputs per variant: search_log.csv (a row per trial) and best.yaml (the base recipe with the
variant's reward and the best trial's hyperparameters, a complete training recipe); and
``<out>/summary.csv`` (the best of each variant)."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import yaml

from quad_rl.config import (ConfigError, EVAL_SEEDS, field, first_line, from_mapping, merge,
                            read_yaml_mapping, require, require_int)
from quad_rl.files import write_atomically, write_csv
from quad_rl.paths import config_dir
from quad_rl.learning.train_config import TrainConfig

# Starts that something reports on, which a search must never see: every study's evaluation
# and evaluation during training (EVAL_SEEDS, in every shipped study and recipe),
# and the robustness table's (quad_rl.learning.robustness.FIRST_SEED, 20 by default).
ROBUSTNESS_FIRST_SEED = 30000  # quad_rl.learning.robustness.FIRST_SEED (checked by the tests)
REPORTED_STARTS = {"the studies' evaluation starts": EVAL_SEEDS,
                   "the robustness table's starts": range(ROBUSTNESS_FIRST_SEED,
                                                          ROBUSTNESS_FIRST_SEED + 20)}
# The training seeds of the studies and shipped recipes (seed + env index, all under 1000):
# a trial trained with one of them would be, bit for bit, a run a study reports on, picked
# for having done well.
STUDY_TRAIN_SEEDS = range(0, 1000)
KINDS = ('log_uniform', 'uniform', 'choices')


@dataclasses.dataclass
class Starts:
    """Evaluation starts: the seeds first .. first + episodes - 1 (one start each)."""

    first: int = field(0, 'Seed of the first start.')
    episodes: int = field(20, 'Starts (episodes), seeds first .. first + episodes - 1.')

    @property
    def seeds(self) -> range:
        return range(self.first, self.first + self.episodes)


@dataclasses.dataclass
class Variant:
    """One reward variant: a folder-safe name and the training-config overrides it applies
    (its reward), which its best.yaml keeps."""

    name: str = field('', 'Folder-safe name.')
    label: str = field('', 'Shown in the progress lines (default: the name).')
    train: dict = field({}, 'Training-config overrides (the reward).')

    def validate(self) -> None:
        require(bool(self.name) and self.name.replace('_', '').replace('-', '').isalnum(),
                'name', self.name, 'letters, digits, - and _')
        require(isinstance(self.train, dict), f'{self.name}.train', self.train, 'a mapping')
        self.label = self.label or self.name


@dataclasses.dataclass
class Sampler:
    """Optuna's TPE sampler. Trial i of every variant is asked with the seed ``seed + i``,
    so a resumed search samples what an uninterrupted one would have (given the same
    results), and the first ``n_startup_trials`` (random) are the same points for every
    variant."""

    seed: int = field(0, 'Seed of trial 0; trial i is asked with seed + i.')
    n_startup_trials: int = field(8, 'Trials sampled at random before TPE models the rest.')

    def validate(self) -> None:
        require_int('sampler.seed', self.seed, 0, 2**31 - 1)
        require_int('sampler.n_startup_trials', self.n_startup_trials, 0, 100000)


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One searched hyperparameter: ``name`` a key of the recipe's ``hyperparameters``
    (a dotted path for a nested one, policy_kwargs.log_std_init), and its distribution."""

    name: str
    kind: str  # one of KINDS
    values: tuple  # (low, high) or the choices

    def distribution(self):
        from optuna.distributions import CategoricalDistribution, FloatDistribution
        if self.kind == 'choices':
            return CategoricalDistribution(list(self.values))
        return FloatDistribution(*self.values, log=self.kind == 'log_uniform')

    def describe(self) -> dict:
        return {self.kind: list(self.values)}


@dataclasses.dataclass
class TuningConfig:
    """config/tuning/<name>.yaml."""

    name: str = field('', 'Folder-safe search name.')
    title: str = field('', 'What the search is for.')
    base: str = field('train_hover.yaml', 'Training recipe under config/ every trial starts '
                      'from (and every best.yaml is).')
    train: dict = field({}, "Training-config overrides of every variant's recipe (kept in "
                        'best.yaml).')
    trial: dict = field({}, 'Training-config overrides of the trials only (where they train, '
                        'e.g. graph: in-process; not in best.yaml).')
    variants: list = field([], 'The reward variants ({name, label, train}); one study each.')
    attention_seed: str = field('run', "run: reward.seed is each trial's training seed (the "
                                "attention's initialisation sampled with it, as "
                                "attention_primary does); fixed: the recipe's")
    trials: int = field(16, 'Trials per variant.')
    steps: int = field(100000, 'Training steps per trial.')
    train_seed: int = field(1000, 'Trial i trains with seed train_seed + i (every variant the '
                            'same seed: paired trials); envs take seed + env index.')
    tuning_starts: dict = field({'first': 20000, 'episodes': 20}, 'Starts the objective (mean '
                                'distance to target over the last 5 s) is measured on.')
    final_starts: dict = field({'first': 40000, 'episodes': 20}, "Fresh starts for the tuned "
                               "recipes' final evaluation: disjoint from the tuning starts.")
    sampler: dict = field({}, 'TPE sampler: {seed, n_startup_trials}.')
    space: dict = field({}, 'hyperparameter -> {log_uniform: [low, high]} | {uniform: [low, '
                        'high]} | {choices: [...]}; the same for every variant.')

    def validate(self) -> None:
        require(bool(self.name) and self.name.replace('_', '').isalnum(), 'name', self.name,
                'letters, digits and _')
        require(isinstance(self.variants, list) and self.variants, 'variants', self.variants,
                'a list of at least one variant')
        require_int('trials', self.trials, 1, 100000)
        require_int('steps', self.steps, 1, 10**10)
        require_int('train_seed', self.train_seed, 0, 2**31 - 1)
        require(self.attention_seed in ('fixed', 'run'), 'attention_seed', self.attention_seed,
                'fixed or run')
        require(isinstance(self.space, dict) and self.space, 'space', self.space,
                'at least one hyperparameter')
        for name in ('train', 'trial', 'sampler', 'tuning_starts', 'final_starts'):
            require(isinstance(getattr(self, name), dict), name, getattr(self, name),
                    'a mapping')


@dataclasses.dataclass
class Search:
    """A loaded, checked search: its config, variants, space, starts and sampler."""

    cfg: TuningConfig
    variants: list  # of Variant
    space: list  # of Parameter
    tuning: Starts
    final: Starts
    sampler: Sampler
    path: Path

    @property
    def name(self) -> str:
        return self.cfg.name

    def recipe(self, variant: Variant) -> dict:
        """The variant's training recipe: the base, the search's overrides, the variant's."""
        data = merge(read_yaml_mapping(config_dir() / self.cfg.base, 'training config'),
                     self.cfg.train)
        return merge(data, variant.train)

    def train_seed(self, slot: int) -> int:
        return self.cfg.train_seed + slot

    def trial_config(self, variant: Variant, slot: int, params: dict) -> TrainConfig:
        """The checked config trial ``slot`` of ``variant`` trains with ``params``: exactly
        ``steps`` steps (no early stop, no evaluation during training), its training seed,
        evaluated at the end on the tuning starts."""
        data = with_hyperparameters(merge(self.recipe(variant), self.cfg.trial), params)
        seed = self.train_seed(slot)
        data.update(seed=seed, total_timesteps=self.cfg.steps, eval_seeds=list(self.tuning.seeds),
                    eval_every_steps=0, stop_distance_m=0.0)
        if self.cfg.attention_seed == 'run':
            data['reward'] = dict(data.get('reward') or {}, seed=seed)
        try:
            return from_mapping(TrainConfig, data)
        except ConfigError as exc:
            raise ConfigError(f'variant {variant.name}: {exc}') from None

    def best_recipe(self, variant: Variant, params: dict) -> dict:
        """best.yaml's content: the variant's recipe with ``params`` (checked)."""
        data = with_hyperparameters(self.recipe(variant), params)
        try:
            from_mapping(TrainConfig, data)
        except ConfigError as exc:
            raise ConfigError(f'variant {variant.name}: {exc}') from None
        return data

    def fingerprint(self, variant: Variant) -> dict:
        """What a variant's study was made for: a study folder of another search (other
        steps, space, starts, recipe, sampler) is refused rather than continued. The number
        of trials is left out: a search may be extended."""
        trial = dataclasses.asdict(self.trial_config(variant, 0, {}))
        trial.pop('seed')
        trial.get('reward', {}).pop('seed', None)
        return json.loads(json.dumps({
            'trial': trial, 'train_seed': self.cfg.train_seed,
            'attention_seed': self.cfg.attention_seed,
            'space': {p.name: p.describe() for p in self.space},
            'sampler': dataclasses.asdict(self.sampler)}))


def with_hyperparameters(data: dict, params: dict) -> dict:
    """``data`` with each of ``params`` (dotted names for nested keys) set in its
    hyperparameters."""
    data = merge(data, {})
    section = data.setdefault('hyperparameters', {})
    for name, value in params.items():
        target = section
        *path, last = name.split('.')
        for key in path:
            target = target.setdefault(key, {})
        target[last] = value
    return data


def nested(params: dict) -> dict:
    """Dotted parameter names as the nested hyperparameters they set."""
    return with_hyperparameters({}, params)['hyperparameters']


# --- the config ----------------------------------------------------------------------------

def tuning_dirs() -> list[Path]:
    """config/tuning/ where it is installed, then in the source tree this module is in."""
    return [config_dir() / 'tuning', Path(__file__).resolve().parents[2] / 'config' / 'tuning']


def shipped_names() -> list[str]:
    return sorted({p.stem for d in tuning_dirs() for p in d.glob('*.yaml')})


def resolve_config_path(name_or_path: str) -> Path:
    """A path, or the name of a search under config/tuning/ (with or without .yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    for folder in tuning_dirs():
        candidate = folder / (path.name if path.suffix == '.yaml' else f'{path.name}.yaml')
        if candidate.is_file():
            return candidate
    raise ConfigError(f'config={name_or_path!r} is invalid: expected a YAML file or one of '
                      f'{", ".join(shipped_names()) or "the searches under config/tuning/"}')


def _parameter(name, spec) -> Parameter:
    require(isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in KINDS,
            f'space.{name}', spec, 'one of {log_uniform: [low, high]}, {uniform: [low, high]}, '
            '{choices: [...]}')
    kind, values = next(iter(spec.items()))
    where = f'space.{name}.{kind}'
    number = (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
              and math.isfinite(v))
    if kind == 'choices':
        require(isinstance(values, list) and values and len(set(map(repr, values))) == len(values)
                and all(number(v) or isinstance(v, (str, bool)) for v in values), where, values,
                'a list of distinct numbers, strings or booleans')
        return Parameter(name, kind, tuple(values))
    require(isinstance(values, list) and len(values) == 2 and all(map(number, values))
            and values[0] < values[1], where, values, 'a list [low, high] with low < high')
    require(kind != 'log_uniform' or values[0] > 0, where, values, 'low > 0 on a log scale')
    return Parameter(name, kind, (float(values[0]), float(values[1])))


def load_search(path: str | Path, trials: int | None = None,
                steps: int | None = None) -> Search:
    """The search of a tuning YAML (``trials`` and ``steps``, when given, over its own),
    checked whole: every variant's trial config at every bound of the space, the batch size
    dividing every rollout, and the starts and training seeds disjoint from what is reported
    on and from each other. A ConfigError (one line) before anything is written."""
    path = resolve_config_path(str(path))
    data = read_yaml_mapping(path, 'tuning config')
    require(trials is None or (isinstance(trials, int) and trials > 0), '--trials', trials,
            'an integer > 0')
    require(steps is None or (isinstance(steps, int) and steps > 0), '--steps', steps,
            'an integer > 0')
    data.update({k: v for k, v in (('trials', trials), ('steps', steps)) if v is not None})
    cfg = from_mapping(TuningConfig, data)
    variants = [from_mapping(Variant, v if isinstance(v, dict) else {'name': v},
                             f'variants[{i}]') for i, v in enumerate(cfg.variants)]
    names = [v.name for v in variants]
    require(len(set(names)) == len(names), 'variants', names, 'distinct names')
    search = Search(cfg, variants, [_parameter(k, v) for k, v in cfg.space.items()],
                    _starts(cfg, 'tuning_starts'), _starts(cfg, 'final_starts'),
                    from_mapping(Sampler, cfg.sampler, 'sampler'), path)
    require((config_dir() / cfg.base).is_file(), 'base', cfg.base,
            f'a training recipe under {config_dir()}')
    for variant in variants:
        for i in range(max(len(p.values) for p in search.space)):
            point = {p.name: p.values[min(i, len(p.values) - 1)] for p in search.space}
            cfg_i = search.trial_config(variant, cfg.trials - 1, point)
            search.best_recipe(variant, point)
        require(cfg_i.algo == 'ppo', f'variant {variant.name}: algo', cfg_i.algo,
                'ppo (the search space is PPO\'s)')
        _check_batches(search, variant, cfg_i)
        _check_seeds(search, cfg_i.n_envs)
    return search


def _starts(cfg: TuningConfig, name: str) -> Starts:
    starts = from_mapping(Starts, getattr(cfg, name), name)
    require_int(f'{name}.first', starts.first, 0, 2**31 - 1)
    require_int(f'{name}.episodes', starts.episodes, 1, 100000)
    return starts


def _values(search: Search, recipe: dict, name: str, default) -> list:
    """Every value hyperparameter ``name`` takes in the search: its choices, or the recipe's
    (SB3's default when it has none)."""
    for p in search.space:
        if p.name == name:
            require(p.kind == 'choices', f'space.{name}', p.describe(), 'choices (integers)')
            return list(p.values)
    return [recipe.get('hyperparameters', {}).get(name, default)]


def _check_batches(search: Search, variant: Variant, cfg: TrainConfig) -> None:
    """Every batch size divides every rollout (n_steps x n_envs): PPO would otherwise
    train on a truncated minibatch in some trials and not in others."""
    recipe = merge(search.recipe(variant), search.cfg.trial)
    n_steps, batches = _values(search, recipe, 'n_steps', 2048), _values(search, recipe,
                                                                         'batch_size', 64)
    for n in n_steps:
        for b in batches:
            require(isinstance(n, int) and isinstance(b, int) and b > 1
                    and (n * cfg.n_envs) % b == 0, 'space.batch_size', batches,
                    f'batch sizes > 1 dividing every rollout, n_steps x n_envs = {n} x '
                    f'{cfg.n_envs} (variant {variant.name})')


def _disjoint(a: range, b: range) -> bool:
    return a.stop <= b.start or b.stop <= a.start


def _seeds(r: range) -> str:
    return f'seeds {r.start}-{r.stop - 1}'


def _check_seeds(search: Search, n_envs: int) -> None:
    """The tuning starts and the final starts disjoint from every reported start and from
    each other; the trials' training seeds (seed + env index) from the studies' and from
    every start (an env's first episode starts where an evaluation of its seed does)."""
    tuning, final = search.tuning.seeds, search.final.seeds
    for name, starts in (('tuning_starts', tuning), ('final_starts', final)):
        value = getattr(search.cfg, name)
        for what, reported in REPORTED_STARTS.items():
            require(_disjoint(starts, reported), name, value,
                    f'starts disjoint from {what} ({_seeds(reported)})')
    require(_disjoint(tuning, final), 'final_starts', search.cfg.final_starts,
            f'starts disjoint from the tuning starts ({_seeds(tuning)})')
    train = range(search.cfg.train_seed, search.cfg.train_seed + search.cfg.trials + n_envs - 1)
    for what, other in ((f'the training seeds of the studies ({_seeds(STUDY_TRAIN_SEEDS)})',
                         STUDY_TRAIN_SEEDS), (f'the tuning starts ({_seeds(tuning)})', tuning),
                        (f'the final starts ({_seeds(final)})', final),
                        *((f'{w} ({_seeds(r)})', r) for w, r in REPORTED_STARTS.items())):
        require(_disjoint(train, other), 'train_seed', search.cfg.train_seed,
                f'training seeds ({_seeds(train)} for {search.cfg.trials} trials of {n_envs} '
                f'envs) disjoint from {what}')


def round_robin(variants: list, trials: int, done: dict) -> list[tuple[int, Any]]:
    """The (trial, variant) pairs still to run, in the order they start: trial i of every
    variant before trial i+1 of any. ``done`` maps a variant's name to its finished
    trials."""
    return [(slot, v) for slot in range(trials) for v in variants
            if slot not in done.get(v.name, set())]


# --- the studies ---------------------------------------------------------------------------

def _optuna():
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def study_path(out: Path, variant: Variant) -> Path:
    return out / variant.name / 'study.db'


def open_study(path: Path, name: str, create: bool = False):
    """The variant's Optuna study in its SQLite file (made with ``create``)."""
    optuna = _optuna()
    storage = optuna.storages.RDBStorage(f'sqlite:///{path}')
    if create:
        return optuna.create_study(study_name=name, storage=storage, direction='minimize',
                                   load_if_exists=True)
    return optuna.load_study(study_name=name, storage=storage)


def sampler_for(search: Search, slot: int):
    """The TPE sampler trial ``slot`` is asked with: seeded by the slot, so the point asked
    depends only on the finished trials, not on how often the search was interrupted."""
    return _optuna().samplers.TPESampler(seed=search.sampler.seed + slot,
                                         n_startup_trials=search.sampler.n_startup_trials)


def slot_of(trial) -> int | None:
    return trial.user_attrs.get('slot')


def finished_slots(study) -> set[int]:
    from optuna.trial import TrialState
    return {slot_of(t) for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}


def recover(study) -> list[int]:
    """After an interrupted search: every trial it left RUNNING is marked FAIL, and each
    trial without a COMPLETE run (interrupted or failed) has its parameters enqueued again
    (once), so that the same trial is asked next; returns those trials."""
    from optuna.trial import TrialState
    trials = study.get_trials(deepcopy=False)
    for t in trials:
        if t.state == TrialState.RUNNING:
            study.tell(t.number, state=TrialState.FAIL)
    done = finished_slots(study)
    waiting = {slot_of(t) for t in trials if t.state == TrialState.WAITING}
    attempts: dict[int, dict] = {}
    for t in sorted(trials, key=lambda t: t.number):
        if t.state in (TrialState.RUNNING, TrialState.FAIL) and slot_of(t) is not None \
                and slot_of(t) not in done:
            attempts[slot_of(t)] = t.params
    for slot in sorted(attempts):
        if slot not in waiting:
            study.enqueue_trial(attempts[slot], user_attrs={'slot': slot})
    return sorted(attempts)


def check_study(search: Search, variant: Variant, out: Path) -> None:
    """A study folder from another search is a ConfigError (nothing is changed)."""
    path = study_path(out, variant)
    if not path.exists():
        return
    try:
        study = open_study(path, variant.name)
    except Exception as exc:  # not a study of this variant (or no study at all)
        raise ConfigError(f'{path} is not a study of variant {variant.name} '
                          f'({first_line(exc) or type(exc).__name__}): delete it or use '
                          'another --out') from None
    stored = study.user_attrs.get('search')
    if stored is None and not study.get_trials(deepcopy=False):
        return  # made, and stopped before it was labelled
    if stored != search.fingerprint(variant):
        raise ConfigError(f'{path} holds another search than {search.name} asks for now (its '
                          'steps, space, starts, recipe or sampler differ): delete that folder '
                          'or use another --out')


# --- the outputs ---------------------------------------------------------------------------

def source_commit() -> str:
    """The commit of the source tree this module runs from (``-dirty`` with changes to its
    tracked files), or 'unknown'."""
    root = Path(__file__).resolve().parents[2]

    def git(*args):
        return subprocess.run(['git', '-C', str(root), *args], capture_output=True, text=True,
                              timeout=30)
    try:
        head = git('rev-parse', 'HEAD')
        if head.returncode:
            return 'unknown'
        dirty = git('status', '--porcelain', '--untracked-files=no').stdout.strip()
        return head.stdout.strip() + ('-dirty' if dirty else '')
    except (OSError, subprocess.SubprocessError):
        return 'unknown'


def _state(trial) -> str:
    name = trial.state.name
    if name == 'FAIL' and 'error' not in trial.user_attrs:
        return 'INTERRUPTED'  # left RUNNING by a stopped search, marked FAIL on resuming
    return name


def log_rows(search: Search, study) -> list[dict]:
    """search_log.csv: a row per trial asked (redone ones twice: INTERRUPTED, then COMPLETE),
    in the order they were asked."""
    rows = []
    for t in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number):
        if t.state.name == 'WAITING':
            continue
        attrs = t.user_attrs
        row = {'trial': slot_of(t), 'number': t.number, 'state': _state(t)}
        row.update({p.name: t.params.get(p.name, '') for p in search.space})
        row.update(value=t.value if t.value is not None else '',
                   crashes=attrs.get('crashes', ''),
                   train_seed=attrs.get('train_seed', ''), steps=attrs.get('train_steps', ''),
                   wall_s=attrs.get('wall_s', ''), commit=attrs.get('commit', ''))
        rows.append(row)
    return rows


def best_trial(study):
    """The COMPLETE trial with the smallest value (the earliest trial on a tie), or None."""
    from optuna.trial import TrialState
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return min(done, key=lambda t: (t.value, slot_of(t)), default=None)


def write_outputs(search: Search, variant: Variant, study, out: Path) -> None:
    """The variant's search_log.csv and, once a trial finished, best.yaml."""
    folder = out / variant.name
    rows = log_rows(search, study)
    if rows:
        write_csv(folder / 'search_log.csv', rows)
    best = best_trial(study)
    if best is None:
        return
    recipe = search.best_recipe(variant, best.params)
    done = len(finished_slots(study))
    attrs = best.user_attrs
    header = '\n'.join('# ' + line for line in textwrap.wrap(
        f'quad-rl train --config best.yaml : {search.cfg.base} with the reward of variant '
        f'{variant.name} ({variant.label}) and the hyperparameters of the best of {done} '
        f'trial(s) of the equal-budget search {search.name} ({search.path.name}, quad-rl '
        f'tune): trial {slot_of(best)}, mean distance over the last 5 s {best.value:.4g} m '
        f'({attrs.get("crashes", "?")} of {attrs.get("episodes", "?")} crashed) on the tuning '
        f'starts ({_seeds(search.tuning.seeds)}) after {attrs.get("train_steps", "?")} steps, '
        f'training seed {attrs.get("train_seed", "?")}, commit {attrs.get("commit", "?")}. '
        f'Evaluate it on the fresh final starts ({_seeds(search.final.seeds)}), not on the '
        'tuning starts.', 93, break_on_hyphens=False)) + '\n'
    write_atomically(folder / 'best.yaml', lambda tmp: Path(tmp).write_text(
        header + yaml.safe_dump(recipe, sort_keys=False)))


def write_summary(search: Search, studies: dict, out: Path) -> None:
    rows = []
    for variant in search.variants:
        best = best_trial(studies[variant.name])
        rows.append({'variant': variant.name,
                     'trials': len(finished_slots(studies[variant.name])),
                     'best_trial': '' if best is None else slot_of(best),
                     'value': '' if best is None else best.value,
                     'crashes': '' if best is None else best.user_attrs.get('crashes', ''),
                     **{p.name: '' if best is None else best.params.get(p.name, '')
                        for p in search.space}})
    write_csv(out / 'summary.csv', rows)


def _format(params: dict) -> str:
    def value(v):
        return f'{v:.3g}' if isinstance(v, float) else str(v)
    return ', '.join(f'{name.split(".")[-1]} {value(v)}' for name, v in params.items())


# --- running -------------------------------------------------------------------------------

@dataclasses.dataclass(eq=False)
class TrialRun:
    """A trial of a variant as a run of the experiment runner (``directory`` and ``cfg`` as
    :class:`quad_rl.experiments.plan.Run` has them), once asked."""

    variant: Variant
    slot: int
    trial: Any = None
    params: dict | None = None
    cfg: TrainConfig | None = None
    directory: Path | None = None
    started: float = 0.0

    @property
    def variant_name(self) -> str:
        return self.variant.name


def trial_dir(out: Path, variant: Variant, slot: int) -> Path:
    return out / variant.name / 'trials' / f'trial_{slot:02d}'


class SearchState:
    """The studies of a search in this process: asking a trial, telling its result,
    writing the outputs and the progress lines."""

    def __init__(self, search: Search, studies: dict, out: Path, say):
        self.search, self.studies, self.out, self.say = search, studies, out, say
        self.commit = source_commit()
        self.rounds = min(len(finished_slots(s)) for s in studies.values())

    def ask(self, run: TrialRun) -> None:
        """Ask the variant's study for trial ``run.slot`` (the enqueued parameters of a trial
        being redone, else the sampler's) and make its config and folder."""
        from quad_rl.experiments.runner import _same_config
        study = self.studies[run.variant.name]
        study.sampler = sampler_for(self.search, run.slot)
        trial = study.ask()
        if slot_of(trial) is None:
            trial.set_user_attr('slot', run.slot)
        elif slot_of(trial) != run.slot:  # enqueued trials are asked in the order they start
            raise RuntimeError(f'variant {run.variant.name}: trial {slot_of(trial)} was asked '
                               f'where trial {run.slot} was due')
        run.params = {p.name: _suggest(trial, p) for p in self.search.space}
        run.cfg = self.search.trial_config(run.variant, run.slot, run.params)
        run.directory = trial_dir(self.out, run.variant, run.slot)
        run.trial = trial
        trial.set_user_attr('train_seed', run.cfg.seed)
        stored = run.directory / 'job.json'
        if stored.exists() and not _same_config(json.loads(stored.read_text())['train'],
                                                run.cfg):
            raise ConfigError(f'{stored} holds another config than trial {run.slot} of '
                              f'{run.variant.name} asks for: delete that folder or use '
                              'another --out')

    def finished(self, run: TrialRun) -> None:
        result = json.loads((run.directory / 'eval.json').read_text())
        trial, wall = run.trial, time.monotonic() - run.started
        for key, value in (('crashes', result['crashes']), ('train_steps', result['train_steps']),
                           ('wall_s', round(wall, 1)), ('commit', self.commit),
                           ('episodes', len(result['episodes']))):
            trial.set_user_attr(key, value)
        value = float(result['mean_distance_last_5s_m'])
        study = self.studies[run.variant.name]
        study.tell(trial, value)
        write_outputs(self.search, run.variant, study, self.out)
        write_summary(self.search, self.studies, self.out)
        best = best_trial(study)
        self.say(f'  {run.variant.name} trial {run.slot} [{run.slot + 1}/'
                 f'{self.search.cfg.trials}]: {_format(run.params)} -> {value:.4f} m '
                 f'({result["crashes"]}/{len(result["episodes"])} crashed), {wall:.0f} s; best '
                 f'of {run.variant.name} {best.value:.4f} m (trial {slot_of(best)})')
        rounds = min(len(finished_slots(s)) for s in self.studies.values())
        if rounds > self.rounds:
            self.rounds = rounds
            self.say(f'after {rounds} trial(s) each, best: ' + '; '.join(
                f'{v.name} {b.value:.4f} m (trial {slot_of(b)})' for v in self.search.variants
                if (b := best_trial(self.studies[v.name])) is not None))

    def failed(self, run: TrialRun, why: str) -> None:
        from optuna.trial import TrialState
        run.trial.set_user_attr('error', why)
        run.trial.set_user_attr('commit', self.commit)
        study = self.studies[run.variant.name]
        study.tell(run.trial, state=TrialState.FAIL)
        write_outputs(self.search, run.variant, study, self.out)
        self.say(f'  FAILED {run.variant.name} trial {run.slot} ({why}): see '
                 f'{run.directory / "job.log"}')

    def write(self, line: str) -> None:
        self.say(line)


def _suggest(trial, p: Parameter):
    if p.kind == 'choices':
        return trial.suggest_categorical(p.name, list(p.values))
    return trial.suggest_float(p.name, *p.values, log=p.kind == 'log_uniform')


def _trial_pool(jobs: int, state: SearchState):
    from quad_rl.experiments.runner import LocalPool

    class TrialPool(LocalPool):
        """The runner's local pool (a ROS domain lease and a child process per run), asking
        each trial of its study only when it starts, so TPE sees every trial finished by
        then."""

        def launch(self, run: TrialRun, evaluations: dict, report) -> bool:
            if run.trial is None:
                state.ask(run)
            if not super().launch(run, evaluations, report):
                return False
            run.started = time.monotonic()
            return True

    return TrialPool(jobs)


def open_studies(search: Search, out: Path) -> dict:
    """Each variant's study (made, and labelled with the search it is for, the first time),
    once every existing one is checked to be of this search; and <out>/tuning.yaml, the
    config it runs."""
    for variant in search.variants:  # all checked before anything is written
        check_study(search, variant, out)
    out.mkdir(parents=True, exist_ok=True)
    write_atomically(out / 'tuning.yaml', lambda tmp: Path(tmp).write_text(
        search.path.read_text()))
    studies = {}
    for variant in search.variants:
        (out / variant.name).mkdir(parents=True, exist_ok=True)
        study = open_study(study_path(out, variant), variant.name, create=True)
        if 'search' not in study.user_attrs:
            study.set_user_attr('search', search.fingerprint(variant))
        studies[variant.name] = study
    return studies


def run_search(search: Search, out: Path, jobs: int = 1, say=None) -> int:
    """Run every trial of every variant not yet finished, round-robin, ``jobs`` at a time;
    0: all finished; 130: interrupted (the same command resumes); 1: a trial failed (its
    job.log says why; the same command redoes it)."""
    def say_(line: str) -> None:
        print(line, flush=True)
    say = say or say_
    require(isinstance(jobs, int) and jobs > 0, 'jobs', jobs, 'an integer > 0')
    studies = open_studies(search, out)
    redo = {}
    for variant in search.variants:
        redo[variant.name] = recover(studies[variant.name])
        write_outputs(search, variant, studies[variant.name], out)
    done = {name: finished_slots(study) for name, study in studies.items()}
    pending = [TrialRun(v, slot) for slot, v in round_robin(search.variants, search.cfg.trials,
                                                            done)]
    say(f'{search.name}: {len(search.variants)} variants ({", ".join(done)}) x '
        f'{search.cfg.trials} trials x {search.cfg.steps} steps, round-robin; '
        f'{sum(map(len, done.values()))} trial(s) already finished, {len(pending)} to run, '
        f'{jobs} at a time; objective: mean distance over the last 5 s on the tuning starts '
        f'({_seeds(search.tuning.seeds)}); out {out}')
    for name, slots in redo.items():
        if slots:
            say(f'  {name}: redoing interrupted or failed trial(s) '
                + ', '.join(map(str, slots)) + ' with the same parameters')
    state = SearchState(search, studies, out, say)
    stopping: list[int] = []
    old = {s: signal.signal(s, lambda signum, _f: stopping.append(signum))
           for s in (signal.SIGINT, signal.SIGTERM)}
    pool = _trial_pool(jobs, state)
    try:
        failed = pool.run(pending, {}, state, stopping)
    finally:
        pool.close()
        for s, handler in old.items():
            signal.signal(s, handler)
    for variant in search.variants:
        write_outputs(search, variant, studies[variant.name], out)
    write_summary(search, studies, out)
    left = len(round_robin(search.variants, search.cfg.trials,
                           {n: finished_slots(s) for n, s in studies.items()}))
    say(f'{search.name}: {left} trial(s) left; wrote {out}/<variant>/search_log.csv, '
        f'best.yaml and {out / "summary.csv"}')
    if stopping:
        print(f'interrupted: {left} trial(s) left; run the same command again to finish them '
              '(an interrupted trial is redone from its checkpoint)', file=sys.stderr,
              flush=True)
        return 130
    return 1 if failed else 0
