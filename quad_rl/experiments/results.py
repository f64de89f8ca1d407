"""An experiment's results: the statistics over seeds (mean and 95 % Student-t interval), the
finished runs' episode logs, and the tables of results.csv and results.md."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from quad_rl.experiments.plan import ExperimentConfig, Run
from quad_rl.files import write_atomically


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


def variants(runs: list[Run]) -> dict[tuple, list[Run]]:
    """The runs grouped by variant, in grid order."""
    grouped: dict[tuple, list[Run]] = {}
    for run in runs:
        grouped.setdefault(run.variant, []).append(run)
    return grouped


def summarize(exp: ExperimentConfig, runs: list[Run], logs: dict[Path, np.ndarray]) -> list[dict]:
    """One row per variant and condition: mean ± 95 % CI over the finished seeds of the
    per-seed means (distance over the last 5 s, crash rate, rotor speed), plus the training
    curve's last tenth (mean episode distance); ``logs``: each finished run's episode log."""
    rows = []
    for variant, group in variants(runs).items():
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


def episode_logs(runs: list[Run]) -> dict[Path, np.ndarray]:
    """Each finished run's training episode log, by run folder."""
    from quad_rl.training import read_episode_log
    return {run.directory: read_episode_log(run.directory / 'episodes.csv')
            for run in runs if run.done()}


def write_results(exp: ExperimentConfig, budget_name: str, runs: list[Run],
                  logs: dict[Path, np.ndarray], directory: Path) -> list[Path]:
    """results.csv and results.md (which shows the figures beside the table)."""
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
    return [csv_path, md_path]
