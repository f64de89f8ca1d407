"""An experiment's plan: its config (config/experiments/<name>.yaml: axes of levels, budgets,
evaluation conditions) and the grid of runs it asks for, each with its validated training
config and its folder."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

from quad_rl.config import (ConfigError, FIRST_EVAL_SEED, field, from_mapping, merge,
                            read_yaml_mapping, require)
from quad_rl.disturbances.params import parse_ros_parameters
from quad_rl.disturbances import build_disturbance
from quad_rl.paths import config_dir
from quad_rl.learning.train_config import TrainConfig

MAX_SEEDS = 1000
MAX_EVAL_EPISODES = 10000


@dataclasses.dataclass
class Budget:
    """How much one experiment costs: steps per run, seeds per variant, evaluation episodes."""

    steps: int = field(100000, 'Training steps per run.')
    seeds: int = field(5, 'Seeds (independent runs) per variant.')
    eval_episodes: int = field(10, 'Held-out evaluation episodes per run and condition.')
    train: dict = field({}, 'Training-config overrides for every run at this budget.')

    def validate(self) -> None:
        for name in ('steps', 'seeds', 'eval_episodes'):
            value = getattr(self, name)
            require(isinstance(value, int) and value > 0, name, value, 'an integer > 0')
        # Every run's config is checked when the study loads: 2**63 seeds would never load.
        for name, most in (('seeds', MAX_SEEDS), ('eval_episodes', MAX_EVAL_EPISODES)):
            require(getattr(self, name) <= most, name, getattr(self, name), f'at most {most}')


@dataclasses.dataclass(eq=False)  # levels are compared (and hashed) by identity
class Level:
    """One value of an axis: a name (folder-safe), a label for tables and figures, and the
    training-config overrides it applies. ``base`` swaps the training recipe (e.g. another
    algorithm's, whose hyperparameters differ)."""

    name: str = field('', 'Folder-safe name.')
    label: str = field('', 'Shown in tables and figures (default: the name).')
    base: str = field('', 'A training recipe under config/ replacing the experiment base.')
    train: dict = field({}, 'Training-config overrides.')

    def validate(self) -> None:
        require(bool(self.name) and self.name.replace('_', '').replace('-', '').isalnum(),
                'name', self.name, 'letters, digits, - and _')
        self.label = self.label or self.name


# The metrics a contrast can compare, per seed (results.RESULT_KEYS and TRAINING_METRICS say
# where each comes from); a contrast's claim says which way is better.
METRICS = ('distance_m', 'uncrashed_distance_m', 'crash_rate', 'rotor_rpm', 'train_distance_m',
           'train_distance_tw_m', 'train_episode_steps')


@dataclasses.dataclass
class Contrast:
    """A primary contrast of a study: variant ``a`` against variant ``b`` on one metric under
    one evaluation condition, and the claim it tests."""

    name: str = field('', 'Folder-safe name of the contrast.')
    a: dict = field({}, 'The first variant: a level name for every axis.')
    b: dict = field({}, 'The second variant: a level name for every axis.')
    condition: str = field('none', 'The evaluation condition both are compared under.')
    metric: str = field('distance_m', 'One of ' + ', '.join(METRICS) + '.')
    claim: str = field('less', 'less: a is below b on the metric (better); greater: above.')

    def validate(self) -> None:
        require(bool(self.name) and self.name.replace('_', '').replace('-', '').isalnum(),
                'name', self.name, 'letters, digits, - and _')
        require(self.metric in METRICS, 'metric', self.metric, f'one of {", ".join(METRICS)}')
        require(self.claim in ('less', 'greater'), 'claim', self.claim, 'less or greater')


@dataclasses.dataclass
class ExperimentConfig:
    """config/experiments/<name>.yaml."""

    name: str = field('', 'Folder-safe experiment name.')
    title: str = field('', 'What it reproduces, for tables and figures.')
    base: str = field('train_hover.yaml', 'Training recipe under config/ every run starts from.')
    train: dict = field({}, 'Training-config overrides for every run.')
    axes: dict = field({}, 'Axis name -> list of levels ({name, label, base, train}); the '
                       'variants are their product.')
    evaluations: dict = field({'none': {}}, 'Condition name -> disturbance parameters '
                              '(config/disturbance.yaml form; {} = none).')
    budgets: dict = field({}, 'Budget name -> {steps, seeds, eval_episodes, train}.')
    default_budget: str = field('reduced', 'The budget used when none is asked for.')
    figure_by: str = field('', 'An axis whose levels get their own row of panels.')
    contrasts: list = field([], 'The primary contrasts ({name, a, b, condition, metric, '
                            'claim}): Welch tests, Holm-corrected across them.')
    attention_seed: str = field('fixed', "fixed: each run's reward.seed as its recipe says; "
                                "run: reward.seed is the run's seed, so a variant's seeds "
                                "sample the attention's initialisation too")

    def validate(self) -> None:
        require(bool(self.name) and self.name.replace('_', '').isalnum(), 'name', self.name,
                'letters, digits and _')
        require(isinstance(self.axes, dict) and self.axes, 'axes', self.axes,
                'at least one axis')
        for axis, levels in self.axes.items():
            require(isinstance(levels, list) and levels, f'axes.{axis}', levels,
                    'a list of levels')
        for name in self.budgets:  # folder names
            require(isinstance(name, str) and name.replace('_', '').replace('-', '').isalnum(),
                    'budgets', name, 'budget names of letters, digits, - and _')
        require(self.default_budget in self.budgets, 'default_budget', self.default_budget,
                f'one of {", ".join(map(str, self.budgets)) or "the budgets (none given)"}')
        require(not self.figure_by or self.figure_by in self.axes, 'figure_by',
                self.figure_by, f'one of {", ".join(map(str, self.axes))}')
        for name, disturbance in self.evaluations.items():
            require(isinstance(name, str) and name.replace('_', '').isalnum(), 'evaluations',
                    name, 'condition names of letters, digits and _')
            require(isinstance(disturbance, dict), f'evaluations.{name}', disturbance,
                    'disturbance parameters (config/disturbance.yaml form; {} = none)')
        require(self.attention_seed in ('fixed', 'run'), 'attention_seed', self.attention_seed,
                'fixed or run')


@dataclasses.dataclass
class Run:
    variant: tuple  # one Level per axis
    seed: int
    cfg: TrainConfig
    directory: Path

    @property
    def variant_name(self) -> str:
        return '__'.join(level.name for level in self.variant)

    def done(self) -> bool:
        return (self.directory / 'result.json').exists()


def shipped_names() -> list[str]:
    """The names of the studies under config/experiments/."""
    return sorted(p.stem for p in (config_dir() / 'experiments').glob('*.yaml'))


def resolve_config_path(name_or_path: str) -> Path:
    """A path, or the name of a config under config/experiments/ (with or without .yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    candidate = config_dir() / 'experiments' / (
        path.name if path.suffix == '.yaml' else f'{path.name}.yaml')
    if candidate.is_file():
        return candidate
    raise ConfigError(f'experiment={name_or_path!r} is invalid: expected a YAML file or one '
                      f'of {", ".join(shipped_names())}')


def load_experiment(path: str | Path) -> ExperimentConfig:
    path = resolve_config_path(str(path))
    exp = from_mapping(ExperimentConfig, read_yaml_mapping(path, 'experiment config'))
    exp.axes = {axis: [from_mapping(Level, level, f'axes.{axis}') for level in levels]
                for axis, levels in exp.axes.items()}
    exp.budgets = {name: from_mapping(Budget, b, f'budgets.{name}')
                   for name, b in exp.budgets.items()}
    exp.contrasts = [_contrast(exp, c, f'contrasts[{i}]') for i, c in enumerate(exp.contrasts)]
    for budget in exp.budgets:  # every run's config checked before anything runs
        plan(exp, budget, Path('.'))
    for name, disturbance in exp.evaluations.items():  # and each condition it is evaluated in
        if disturbance:
            try:
                build_disturbance(parse_ros_parameters(disturbance)[1])
            except ConfigError as exc:
                raise ConfigError(f'evaluations.{name}.{exc}') from None
    return exp


def _contrast(exp: ExperimentConfig, data, where: str) -> Contrast:
    require(isinstance(data, dict), where, data, 'a mapping')
    contrast = from_mapping(Contrast, data, where)
    for side in ('a', 'b'):
        chosen = getattr(contrast, side)
        require(isinstance(chosen, dict) and set(chosen) == set(exp.axes), f'{where}.{side}',
                chosen, f'a level for each axis ({", ".join(exp.axes)})')
        for axis, level in chosen.items():
            names = [lv.name for lv in exp.axes[axis]]
            require(level in names, f'{where}.{side}.{axis}', level, f'one of {", ".join(names)}')
    require(contrast.condition in exp.evaluations, f'{where}.condition', contrast.condition,
            f'one of {", ".join(exp.evaluations)}')
    return contrast


def select(exp: ExperimentConfig, runs: list[Run], only: list[str]) -> list[Run]:
    """The runs whose variant has, on each axis named in ``only`` (``AXIS=LEVEL[,LEVEL...]``
    each), one of the levels named: a costly budget may run the variants of some contrasts
    first, in the same run folders, and the rest later."""
    chosen: dict[str, list[str]] = {}
    for item in only:
        axis, _, names = item.partition('=')
        require(axis in exp.axes and names, '--only', item,
                f'AXIS=LEVEL[,LEVEL...] with an axis of {", ".join(exp.axes)}')
        known = [level.name for level in exp.axes[axis]]
        for name in names.split(','):
            require(name in known, f'--only {axis}', name, f'one of {", ".join(known)}')
        chosen[axis] = chosen.get(axis, []) + names.split(',')
    index = {axis: i for i, axis in enumerate(exp.axes)}
    return [run for run in runs
            if all(run.variant[index[axis]].name in names for axis, names in chosen.items())]


def in_run_order(runs: list[Run]) -> list[Run]:
    """The runs in the order a study runs them: seed by seed (every variant's first seed,
    then every variant's second, ...), grid order within a seed, so that a study stopped
    part-way has about as many finished seeds of each variant and its contrasts a p early."""
    return sorted(runs, key=lambda run: run.seed)


def experiment_dir(exp: ExperimentConfig, budget: str, out: Path) -> Path:
    return out / exp.name / budget


def plan(exp: ExperimentConfig, budget_name: str, out: Path) -> list[Run]:
    """Every run of the grid at this budget, each with its validated training config."""
    require(budget_name in exp.budgets, 'budget', budget_name,
            f'one of {", ".join(exp.budgets)}')
    budget = exp.budgets[budget_name]
    eval_seeds = list(range(FIRST_EVAL_SEED, FIRST_EVAL_SEED + budget.eval_episodes))
    root = experiment_dir(exp, budget_name, out) / 'runs'
    runs = []
    for variant in itertools.product(*exp.axes.values()):
        bases = [level.base for level in variant if level.base]
        require(len(bases) <= 1, 'base', bases, 'at most one axis level with a base')
        data = merge(read_yaml_mapping(config_dir() / (bases[0] if bases else exp.base),
                                       'training config'), exp.train)
        for level in variant:
            data = merge(data, level.train)
        data = merge(data, budget.train)
        for seed in range(budget.seeds):
            # Every run trains exactly its budget: no stopping early once it hovers.
            data.update(seed=seed, total_timesteps=budget.steps, eval_seeds=eval_seeds,
                        eval_every_steps=0, stop_distance_m=0.0)
            reward = data.get('reward') or {}
            if exp.attention_seed == 'run' and isinstance(reward, dict):  # else a ConfigError
                data['reward'] = dict(reward, seed=seed)
            where = 'experiment run ' + ', '.join(
                f'{axis}={level.name}' for axis, level in zip(exp.axes, variant))
            try:
                cfg = from_mapping(TrainConfig, data)
            except ConfigError as exc:
                raise ConfigError(f'{where}: {exc}') from None
            runs.append(Run(variant, seed, cfg, root / '__'.join(
                level.name for level in variant) / f'seed_{seed}'))
    return runs
