"""An experiment's figures: training.png (training curves per variant) and evaluation.png
(distance and rotor speed against time in the held-out episodes, per condition), each a mean
with its 95 % interval over seeds."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from quad_rl.learning.evaluation import SERIES
from quad_rl.experiments.plan import ExperimentConfig, Run
from quad_rl.experiments.results import mean_ci, variants
from quad_rl.files import write_atomically

CURVE_BINS = 40


def write_figures(exp: ExperimentConfig, budget_name: str, runs: list[Run],
                  logs: dict[Path, np.ndarray], directory: Path) -> list[Path]:
    """training.png and evaluation.png; ``logs``: each finished run's episode log."""
    training, evaluation = directory / 'training.png', directory / 'evaluation.png'
    plot_training(exp, runs, logs, training, exp.budgets[budget_name].steps)
    plot_evaluations(exp, runs, evaluation)
    return [training, evaluation]


def _label(variant: tuple, skip: str = '') -> str:
    axes = [level for level in variant if level is not skip]
    return ', '.join(level.label for level in axes)


def _panel_groups(exp: ExperimentConfig, runs: list[Run]):
    """(row title, [(label, runs)]) per level of figure_by (one row if none)."""
    grouped = variants(runs)
    if not exp.figure_by:
        return [('', [(_label(v), g) for v, g in grouped.items()])]
    index = list(exp.axes).index(exp.figure_by)
    return [(level.label, [(_label(v, v[index]), g) for v, g in grouped.items()
                           if v[index] is level]) for level in exp.axes[exp.figure_by]]


def _band(ax, x, per_seed: np.ndarray, label: str, color) -> None:
    """Mean over seeds (rows) with its 95 % CI band."""
    stats = [mean_ci(per_seed[:, j]) for j in range(per_seed.shape[1])]
    mean = np.array([s[0] for s in stats])
    half = np.nan_to_num(np.array([s[1] for s in stats]))
    ax.plot(x, mean, color=color, lw=1.5, label=label)
    ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.2, lw=0)


def _finish_panels(axes) -> None:
    """The legend on the first panel with lines (with --only, the first may have none) and
    'no finished run' on each panel without."""
    legend = False
    for ax in axes:
        if not ax.get_legend_handles_labels()[0]:
            ax.text(0.5, 0.5, 'no finished run', ha='center', va='center',
                    transform=ax.transAxes, fontsize=9, color='0.4')
        elif not legend:
            ax.legend(fontsize=7)
            legend = True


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
    _finish_panels(axes.flat)
    fig.suptitle(f'{exp.title or exp.name}\ntraining (mean, 95 % CI over seeds)', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=100, format='png'))
    plt.close(fig)


def plot_evaluations(exp: ExperimentConfig, runs: list[Run], path: Path) -> None:
    """Per condition: distance to target and mean rotor speed against time in the held-out
    episodes, mean and 95 % CI over seeds of each seed's episode mean. One condition: a row
    per figure_by level, the two side by side; several: a column per condition."""
    from quad_rl.sim.physics import SimConfig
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
    _finish_panels(grid.flat)
    # Two lines: a study's title alone can be wider than a two-panel figure.
    fig.suptitle(f'{exp.title or exp.name}\nevaluation (mean, 95 % CI over seeds)', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=100, format='png'))
    plt.close(fig)
