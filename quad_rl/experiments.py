"""The paper's studies (§6) as experiments: a grid of training runs (axes of variants x seeds)
over the ROS graph, run in parallel, each run evaluated under one or more disturbance
conditions on the same environment metric (distance to target, rotor speed, crashes), never on
its own reward. Resumable: a finished run is never redone, an interrupted one continues from
its checkpoint. Writes results.csv, results.md, training.png and evaluation.png.

Layout: ``<out>/<experiment>/<budget>/runs/<variant>/seed_<k>/`` per run (job.json, job.log,
the training run's files, eval_<condition>.json/.npz, result.json when finished)."""

from __future__ import annotations

import argparse
import copy
import dataclasses
import itertools
import json
import os
import random
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import yaml

from quad_rl.config import ConfigError, field, from_mapping, require
from quad_rl.paths import config_dir
from quad_rl.files import write_atomically
from quad_rl.evaluation import SERIES
from quad_rl.train_config import TrainConfig

FIRST_EVAL_SEED = 10000
CURVE_BINS = 40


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

    def validate(self) -> None:
        require(bool(self.name) and self.name.replace('_', '').isalnum(), 'name', self.name,
                'letters, digits and _')
        require(isinstance(self.axes, dict) and self.axes, 'axes', self.axes,
                'at least one axis')
        for axis, levels in self.axes.items():
            require(isinstance(levels, list) and levels, f'axes.{axis}', levels,
                    'a list of levels')
        require(self.default_budget in self.budgets, 'default_budget', self.default_budget,
                f'one of {", ".join(self.budgets) or "the budgets (none given)"}')
        require(not self.figure_by or self.figure_by in self.axes, 'figure_by',
                self.figure_by, f'one of {", ".join(self.axes)}')
        for name in self.evaluations:
            require(name.replace('_', '').isalnum(), 'evaluations', name,
                    'condition names of letters, digits and _')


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


def merge(base: dict, overrides: dict) -> dict:
    """``overrides`` merged into a copy of ``base``, mappings key by key."""
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_config_path(name_or_path: str) -> Path:
    """A path, or the name of a config under config/experiments/ (with or without .yaml)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = config_dir() / 'experiments'
    candidate = shipped / (path.name if path.suffix == '.yaml' else f'{path.name}.yaml')
    if candidate.is_file():
        return candidate
    names = ', '.join(sorted(p.stem for p in shipped.glob('*.yaml')))
    raise ConfigError(f'experiment={name_or_path!r} is invalid: expected a YAML file or one '
                      f'of {names}')


def _read_yaml(path: Path, what: str) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f'cannot read {what} {path}: {exc}'.splitlines()[0]) from None
    require(isinstance(data, dict), what, str(path), 'a YAML mapping')
    return data


def load_experiment(path: str | Path) -> ExperimentConfig:
    path = resolve_config_path(str(path))
    exp = from_mapping(ExperimentConfig, _read_yaml(path, 'experiment config'))
    exp.axes = {axis: [from_mapping(Level, level, f'axes.{axis}') for level in levels]
                for axis, levels in exp.axes.items()}
    exp.budgets = {name: from_mapping(Budget, b, f'budgets.{name}')
                   for name, b in exp.budgets.items()}
    for budget in exp.budgets:  # every run's config checked before anything runs
        plan(exp, budget, Path('.'))
    return exp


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
        data = merge(_read_yaml(config_dir() / (bases[0] if bases else exp.base),
                                'training config'), exp.train)
        for level in variant:
            data = merge(data, level.train)
        data = merge(data, budget.train)
        for seed in range(budget.seeds):
            data.update(seed=seed, total_timesteps=budget.steps, eval_seeds=eval_seeds)
            where = 'experiment run ' + ', '.join(
                f'{axis}={level.name}' for axis, level in zip(exp.axes, variant))
            try:
                cfg = from_mapping(TrainConfig, data)
            except ConfigError as exc:
                raise ConfigError(f'{where}: {exc}') from None
            runs.append(Run(variant, seed, cfg, root / '__'.join(
                level.name for level in variant) / f'seed_{seed}'))
    return runs


# --- one run (a child process) -------------------------------------------------------------

def run_job(run_dir: Path, env_factory=None) -> int:
    """Train (or resume) one run, then evaluate it under each condition not yet evaluated;
    ``env_factory`` makes the training envs (see :func:`quad_rl.training.train`)."""
    from quad_rl.processes import apply_ros_environment
    from quad_rl.evaluation import evaluate
    from quad_rl.training import request_stop, train

    spec = json.loads((run_dir / 'job.json').read_text())
    cfg = from_mapping(TrainConfig, spec['train'])
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    if cfg.graph != 'in-process':
        apply_ros_environment()
    try:
        if not (run_dir / 'final.zip').exists():
            train(cfg, run_dir.parent, run_dir=run_dir, progress=False,
                  env_factory=env_factory)
        summaries = {}
        for condition, disturbance in spec['evaluations'].items():
            summary_path = run_dir / f'eval_{condition}.json'
            if not summary_path.exists():
                result = evaluate(run_dir / 'final.zip',
                                  dataclasses.replace(cfg, disturbance=disturbance),
                                  cfg.eval_seeds, vecnorm_path=run_dir / 'final_vecnormalize.pkl')
                _save_evaluation(result, run_dir, condition)
            summaries[condition] = json.loads(summary_path.read_text())
    except KeyboardInterrupt:
        return 130
    trained = json.loads((run_dir / 'eval.json').read_text())
    result = {'train_steps': trained['train_steps'], 'train_wall_s': trained['train_wall_s'],
              'train_steps_per_s': trained['train_steps_per_s'], 'conditions': summaries}
    write_atomically(run_dir / 'result.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
    return 0


def _save_evaluation(result: dict, run_dir: Path, condition: str) -> None:
    """The per-step series (episodes x steps, NaN after a crash) to .npz, the rest to .json
    (written last: it marks the condition done)."""
    length = max(len(e['distance_m']) for e in result['episodes'])
    arrays = {}
    for name in SERIES:
        series = np.full((len(result['episodes']), length), np.nan)
        for i, e in enumerate(result['episodes']):
            series[i, :len(e[name])] = e[name]
        arrays[name] = series
    write_atomically(run_dir / f'eval_{condition}.npz',
                     lambda tmp: np.savez(open(tmp, 'wb'), **arrays))
    summary = {k: v for k, v in result.items() if k != 'episodes'}
    summary['crash_rate'] = result['crashes'] / len(result['episodes'])
    write_atomically(run_dir / f'eval_{condition}.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)))


# --- the grid (this process) ---------------------------------------------------------------

# ROS domain ids for the runs: the other range ROS documents as safe on Linux, so runs never
# share a domain with the tests and tools that draw theirs from 1..101.
RUN_DOMAINS = range(215, 233)


def _free_domain(used: set[int]) -> int:
    taken = used | {int(os.environ.get('ROS_DOMAIN_ID') or -1)}
    free = [d for d in RUN_DOMAINS if d not in taken] or [
        d for d in range(1, 102) if d not in taken]
    return random.choice(free)


def run_experiment(exp: ExperimentConfig, budget_name: str, out: Path, jobs: int,
                   progress: bool = True) -> int:
    """Run every unfinished run of the grid, ``jobs`` at a time, each its own process on its
    own ROS domain; write the results. 0: all finished; 130: interrupted (re-run the same
    command to finish); 1: a run failed (its job.log says why)."""
    from quad_rl.processes import die_with_parent, ros_environment
    from tqdm import tqdm

    runs = plan(exp, budget_name, out)
    for run in runs:
        stored = run.directory / 'job.json'
        if stored.exists() and not _same_config(json.loads(stored.read_text())['train'],
                                                run.cfg):
            raise ConfigError(f'{stored} holds another config than {exp.name} asks for now: '
                              'delete that run folder or use another --out')
    pending = [run for run in runs if not run.done()]
    print(f'{exp.name} [{budget_name}]: {len(runs)} runs ({len(runs) - len(pending)} already '
          f'finished), {len(pending)} to run, {jobs} at a time, '
          f'{exp.budgets[budget_name].steps} steps each')
    stopping = []

    def ask_stop(signum, _frame):
        stopping.append(signum)
        for proc, _, _ in running:
            proc.send_signal(signal.SIGINT)

    running: list[tuple[subprocess.Popen, Run, int]] = []
    old = {s: signal.signal(s, ask_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    failed, bar = [], tqdm(total=len(pending), unit='run', disable=not (progress and pending))
    try:
        queue = list(pending)
        while queue or running:
            while queue and len(running) < jobs and not stopping:
                run = queue.pop(0)
                run.directory.mkdir(parents=True, exist_ok=True)
                spec = {'train': _as_mapping(run.cfg), 'evaluations': exp.evaluations}
                write_atomically(run.directory / 'job.json',
                                 lambda tmp, s=spec: Path(tmp).write_text(json.dumps(s)))
                domain = _free_domain({d for _, _, d in running})
                env = dict(os.environ, **ros_environment(domain), PYTHONUNBUFFERED='1')
                with open(run.directory / 'job.log', 'a') as log:
                    proc = subprocess.Popen(
                        [sys.executable, '-m', 'quad_rl.cli', 'experiment', '--job',
                         str(run.directory)], stdout=log, stderr=subprocess.STDOUT, env=env,
                        start_new_session=True, preexec_fn=die_with_parent)
                running.append((proc, run, domain))
            time.sleep(0.2)
            for entry in [e for e in running if e[0].poll() is not None]:
                running.remove(entry)
                proc, run, _ = entry
                if proc.returncode == 0:
                    bar.update(1)
                    bar.write(f'  finished {run.variant_name} seed {run.seed}: '
                              f'{_headline(run)}')
                elif not stopping:
                    failed.append(run)
                    bar.write(f'  FAILED {run.variant_name} seed {run.seed} (exit '
                              f'{proc.returncode}): see {run.directory / "job.log"}')
            if stopping:
                queue.clear()
    finally:
        bar.close()
        for proc, _, _ in running:
            proc.kill()
        for s, handler in old.items():
            signal.signal(s, handler)
    finished = [run for run in runs if run.done()]
    if finished:
        files = write_results(exp, budget_name, runs, experiment_dir(exp, budget_name, out))
        print(f'{len(finished)}/{len(runs)} runs finished; wrote ' + ', '.join(map(str, files)))
    if stopping:
        print(f'interrupted: {len(runs) - len(finished)} run(s) left; run the same command '
              'again to finish only those', file=sys.stderr)
        return 130
    return 1 if failed else 0


def _same_config(stored: dict, cfg: TrainConfig) -> bool:
    """Whether a run folder's stored config is ``cfg`` (fields added since it was written
    count as their defaults)."""
    try:
        return from_mapping(TrainConfig, stored) == from_mapping(TrainConfig, _as_mapping(cfg))
    except ConfigError:
        return False


def _as_mapping(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _headline(run: Run) -> str:
    result = json.loads((run.directory / 'result.json').read_text())
    return ', '.join(f'{c} {s["mean_distance_last_5s_m"]:.3f} m ({s["crashes"]} crashed)'
                     for c, s in result['conditions'].items()) + \
        f'; {result["train_steps_per_s"]:.0f} steps/s'


# --- statistics, tables and figures --------------------------------------------------------

def mean_ci(values) -> tuple[float, float, int]:
    """Mean and the half-width of its 95 % Student-t confidence interval over the finite
    values (NaN half-width for fewer than two)."""
    from scipy import stats
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    n = len(values)
    if n == 0:
        return float('nan'), float('nan'), 0
    if n == 1:
        return float(values[0]), float('nan'), 1
    half = stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / np.sqrt(n)
    return float(values.mean()), float(half), n


def _fmt(mean: float, half: float, digits: int = 3) -> str:
    if not np.isfinite(mean):
        return 'n/a'
    return f'{mean:.{digits}f}' + (f' ± {half:.{digits}f}' if np.isfinite(half) else '')


def _variants(runs: list[Run]) -> dict[tuple, list[Run]]:
    grouped: dict[tuple, list[Run]] = {}
    for run in runs:
        grouped.setdefault(run.variant, []).append(run)
    return grouped


def _label(variant: tuple, skip: str = '') -> str:
    axes = [level for level in variant if level is not skip]
    return ', '.join(level.label for level in axes)


def summarize(exp: ExperimentConfig, runs: list[Run], logs: dict[Path, np.ndarray]) -> list[dict]:
    """One row per variant and condition: mean ± 95 % CI over the finished seeds of the
    per-seed means (distance over the last 5 s, crash rate, rotor speed), plus the training
    curve's last tenth (mean episode distance); ``logs``: each finished run's episode log."""
    rows = []
    for variant, group in _variants(runs).items():
        done = [run for run in group if run.done()]
        results = [json.loads((run.directory / 'result.json').read_text()) for run in done]
        tail = [_training_tail(logs[run.directory]) for run in done]
        for condition in exp.evaluations:
            per_seed = [r['conditions'][condition] for r in results]
            row = {axis: level.label for axis, level in zip(exp.axes, variant)}
            row.update(condition=condition, seeds=len(done), of=len(group))
            for key, name in (('mean_distance_last_5s_m', 'distance_m'),
                              ('crash_rate', 'crash_rate'), ('mean_rotor_rpm', 'rotor_rpm')):
                row[name], row[f'{name}_ci95'], _ = mean_ci([s[key] for s in per_seed])
            row['train_distance_m'], row['train_distance_m_ci95'], _ = mean_ci(tail)
            rows.append(row)
    return rows


def _training_tail(log: np.ndarray) -> float:
    if log.size == 0:
        return float('nan')
    last = log['timesteps'] >= 0.9 * log['timesteps'].max()
    return float(np.mean(log['mean_distance_m'][last]))


def write_results(exp: ExperimentConfig, budget_name: str, runs: list[Run],
                  directory: Path) -> list[Path]:
    from quad_rl.training import read_episode_log
    logs = {run.directory: read_episode_log(run.directory / 'episodes.csv')
            for run in runs if run.done()}
    rows = summarize(exp, runs, logs)
    columns = list(rows[0])
    csv_path = directory / 'results.csv'
    write_atomically(csv_path, lambda tmp: Path(tmp).write_text(
        ','.join(columns) + '\n' + ''.join(
            ','.join(str(row[c]) for c in columns) + '\n' for row in rows)))
    budget = exp.budgets[budget_name]
    header = list(exp.axes) + ['condition', 'seeds', 'distance [m]', 'crash rate',
                               'rotor speed [rpm]', 'train distance [m]']
    lines = [f'# {exp.title or exp.name} [{budget_name}]', '',
             f'{budget.steps} training steps per run, {budget.eval_episodes} evaluation '
             'episodes per run and condition; mean ± 95 % CI (Student t) over seeds. '
             'Distance: mean distance to target over the last 5 s of each evaluation '
             'episode; train distance: mean episode distance over the last tenth of training.',
             '', '| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    for row in rows:
        lines.append('| ' + ' | '.join(
            [row[a] for a in exp.axes]
            + [row['condition'], f'{row["seeds"]}/{row["of"]}',
               _fmt(row['distance_m'], row['distance_m_ci95']),
               _fmt(row['crash_rate'], row['crash_rate_ci95'], 2),
               _fmt(row['rotor_rpm'], row['rotor_rpm_ci95'], 0),
               _fmt(row['train_distance_m'], row['train_distance_m_ci95'])]) + ' |')
    lines += ['', '![training](training.png)', '', '![evaluation](evaluation.png)', '']
    md_path = directory / 'results.md'
    write_atomically(md_path, lambda tmp: Path(tmp).write_text('\n'.join(lines)))
    training, evaluation = directory / 'training.png', directory / 'evaluation.png'
    plot_training(exp, runs, logs, training, budget.steps)
    plot_evaluations(exp, runs, evaluation)
    return [csv_path, md_path, training, evaluation]


def _panel_groups(exp: ExperimentConfig, runs: list[Run]):
    """(row title, [(label, runs)]) per level of figure_by (one row if none)."""
    variants = _variants(runs)
    if not exp.figure_by:
        return [('', [(_label(v), g) for v, g in variants.items()])]
    index = list(exp.axes).index(exp.figure_by)
    return [(level.label, [(_label(v, v[index]), g) for v, g in variants.items()
                           if v[index] is level]) for level in exp.axes[exp.figure_by]]


def _band(ax, x, per_seed: np.ndarray, label: str, color) -> None:
    """Mean over seeds (rows) with its 95 % CI band."""
    stats = [mean_ci(per_seed[:, j]) for j in range(per_seed.shape[1])]
    mean = np.array([s[0] for s in stats])
    half = np.nan_to_num(np.array([s[1] for s in stats]))
    ax.plot(x, mean, color=color, lw=1.5, label=label)
    ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.2, lw=0)


def _figure(rows: int, cols: int):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, max(3.6, 2.6 * rows)), squeeze=False,
                             constrained_layout=True)
    return plt, fig, axes


def plot_training(exp: ExperimentConfig, runs: list[Run], logs: dict[Path, np.ndarray],
                  path: Path, steps: int) -> None:
    """Training curves per variant (mean and 95 % CI over seeds, in bins of steps): the
    environment's metrics, the same for every variant, and the own reward's return."""
    groups = _panel_groups(exp, runs)
    metrics = (('mean_distance_m', 'episode mean distance [m]'),
               ('env_return', 'episode env return ΣD'),
               ('reward_return', 'own reward return (scales differ)'))
    plt, fig, axes = _figure(len(groups), len(metrics))
    edges = np.linspace(0, steps, CURVE_BINS + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    for r, (title, lines) in enumerate(groups):
        for i, (label, group) in enumerate(lines):
            seeds = [logs[run.directory] for run in group if run.done()]
            seeds = [log for log in seeds if log.size]
            if not seeds:
                continue
            for c, (key, ylabel) in enumerate(metrics):
                binned = np.full((len(seeds), CURVE_BINS), np.nan)
                for s, log in enumerate(seeds):
                    which = np.clip(np.digitize(log['timesteps'], edges) - 1, 0, CURVE_BINS - 1)
                    for b in np.unique(which):
                        binned[s, b] = np.mean(log[key][which == b])
                _band(axes[r, c], centres, binned, label, f'C{i}')
                axes[r, c].set_ylabel(ylabel)
        for c in range(len(metrics)):
            axes[r, c].set_title(title, fontsize=9)
            axes[r, c].set_xlabel('training steps')
        axes[r, 0].set_yscale('log')
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f'{exp.title or exp.name}: training (mean, 95 % CI over seeds)', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=100, format='png'))
    plt.close(fig)


def plot_evaluations(exp: ExperimentConfig, runs: list[Run], path: Path) -> None:
    """Per condition: distance to target and mean rotor speed against time in the held-out
    episodes, mean and 95 % CI over seeds of each seed's episode mean. One condition: a row
    per figure_by level, the two side by side; several: a column per condition."""
    from quad_rl.physics import SimConfig
    dt = 1.0 / SimConfig().ctrl_freq_hz
    groups = _panel_groups(exp, runs)
    conditions = list(exp.evaluations)
    if len(conditions) == 1:
        plt, fig, grid = _figure(len(groups), 2)

        def panel(r, c, k):
            return grid[r, k]
    else:
        plt, fig, grid = _figure(2 * len(groups), len(conditions))

        def panel(r, c, k):
            return grid[2 * r + k, c]
    for r, (title, lines) in enumerate(groups):
        for c, condition in enumerate(conditions):
            for i, (label, group) in enumerate(lines):
                done = [run for run in group if run.done()]
                if not done:
                    continue
                data = [np.load(run.directory / f'eval_{condition}.npz') for run in done]
                for k, name in enumerate(SERIES):
                    length = max(d[name].shape[1] for d in data)
                    per_seed = np.full((len(data), length), np.nan)
                    for s, d in enumerate(data):
                        with warnings.catch_warnings():  # all-NaN columns: after every crash
                            warnings.simplefilter('ignore', RuntimeWarning)
                            per_seed[s, :d[name].shape[1]] = np.nanmean(d[name], axis=0)
                    _band(panel(r, c, k), np.arange(length) * dt, per_seed, label, f'C{i}')
            for k, ylabel in enumerate(('distance to target [m]', 'mean rotor speed [rpm]')):
                ax = panel(r, c, k)
                ax.set_ylabel(ylabel)
                ax.set_xlabel('time [s]')
                ax.set_title(f'{title + ": " if title else ""}{condition}', fontsize=9)
            panel(r, c, 0).set_ylim(bottom=0.0)
    panel(0, 0, 0).legend(fontsize=7)
    fig.suptitle(f'{exp.title or exp.name}: evaluation (mean, 95 % CI over seeds)', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=100, format='png'))
    plt.close(fig)


# --- command line --------------------------------------------------------------------------

def main(argv=None, env_factory=None) -> int:
    """``quad-rl experiment``; ``env_factory`` makes a graph run's envs (the command line
    passes the ROS side's)."""
    parser = argparse.ArgumentParser(
        prog='quad-rl experiment', description='Run one of the paper\'s studies: every run of '
        'its grid (resumable), then results.md/csv and the figures.')
    parser.add_argument('config', nargs='?', help='experiment YAML, or the name of one under '
                        'config/experiments/ (e.g. fig5_6_learning_rates)')
    parser.add_argument('--budget', help='a budget named in the config (default: its '
                        'default_budget, a reduced one)')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                        help='runs at a time (default: the core count)')
    parser.add_argument('--out', default='runs/experiments',
                        help='output root (default: runs/experiments)')
    parser.add_argument('--dry-run', action='store_true',
                        help='list the runs and what is left, run nothing')
    parser.add_argument('--job', help=argparse.SUPPRESS)  # one run, in a child process
    args = parser.parse_args(argv)
    if args.job:
        return run_job(Path(args.job), env_factory)
    try:
        if not args.config:
            raise ConfigError('config is missing: expected an experiment YAML or one of '
                              + ', '.join(sorted(p.stem for p in
                                                 (config_dir() / 'experiments').glob('*.yaml'))))
        require(args.jobs > 0, 'jobs', args.jobs, 'an integer > 0')
        exp = load_experiment(args.config)
        budget = args.budget or exp.default_budget
        if args.dry_run:
            runs = plan(exp, budget, Path(args.out))
            for run in runs:
                print(f'{"done" if run.done() else "todo"}  {run.directory}')
            b = exp.budgets[budget]
            print(f'{len(runs)} runs x {b.steps} steps = {len(runs) * b.steps} training steps, '
                  f'{len(runs) * len(exp.evaluations) * b.eval_episodes} evaluation episodes')
            return 0
        return run_experiment(exp, budget, Path(args.out), args.jobs)
    except ConfigError as exc:
        print(f'quad-rl experiment: error: {exc}', file=sys.stderr)
        return 2
