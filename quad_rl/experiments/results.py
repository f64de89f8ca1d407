"""An experiment's results: the statistics over seeds (mean and 95 % Student-t interval;
crash rates with a Wilson interval over the evaluation episodes), the study's contrasts
(Welch tests, Holm-corrected, each with its verdict), the finished runs' episode logs, and
the tables of results.csv, contrasts.csv and results.md."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from quad_rl.experiments.plan import ExperimentConfig, Run
from quad_rl.files import write_atomically, write_csv
from quad_rl.analysis.stats import holm, mean_ci, wilson


# The family-wise error rate of a study's contrasts.
ALPHA = 0.05
# A row's metric -> its key in a run's result.json condition summary.
RESULT_KEYS = {'distance_m': 'mean_distance_last_5s_m', 'crash_rate': 'crash_rate',
               'rotor_rpm': 'mean_rotor_rpm',
               'uncrashed_distance_m': 'mean_distance_last_5s_m_uncrashed'}
# The metrics of the training episode log's last tenth: the mean of the episodes' mean
# distances (every episode alike, so short episodes count as much as long ones), the mean
# distance over all steps (time-weighted), and the mean episode length (survival), steps.
TRAINING_METRICS = ('train_distance_m', 'train_distance_tw_m', 'train_episode_steps')


def verdict(claim: str, mean_a: float, mean_b: float, p_adjusted: float) -> str:
    """'holds' when the adjusted p is under ALPHA in the claimed direction, 'contradicted'
    when it is under ALPHA the other way, 'not shown' otherwise (too few seeds included)."""
    if not np.isfinite(p_adjusted) or p_adjusted >= ALPHA:
        return 'not shown'
    return 'holds' if (mean_a < mean_b) == (claim == 'less') else 'contradicted'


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
    per-seed means (distance over the last 5 s, of every and of the uncrashed episodes, crash
    rate, rotor speed), plus the training log's last tenth (TRAINING_METRICS); ``logs``: each
    finished run's episode log."""
    rows = []
    for variant, group in variants(runs).items():
        done = [run for run in group if run.done()]
        results = [json.loads((run.directory / 'result.json').read_text()) for run in done]
        tails = {m: [_training_tail(logs[run.directory], m) for run in done]
                 for m in TRAINING_METRICS}
        for condition in exp.evaluations:
            per_seed = [r['conditions'][condition] for r in results]
            row = {axis: level.label for axis, level in zip(exp.axes, variant)}
            row.update(condition=condition, seeds=len(done), of=len(group))
            for name, key in RESULT_KEYS.items():
                row[name], row[f'{name}_ci95'], _ = mean_ci([s[key] for s in per_seed])
            row['crashes'] = sum(s['crashes'] for s in per_seed)
            row['episodes'] = sum(_episodes(run, condition) for run in done)
            row['crash_rate_wilson_lo'], row['crash_rate_wilson_hi'] = wilson(
                row['crashes'], row['episodes'])
            for metric, values in tails.items():
                row[metric], row[f'{metric}_ci95'], _ = mean_ci(values)
            rows.append(row)
    return rows


def _episodes(run: Run, condition: str) -> int:
    """How many evaluation episodes a finished run flew under ``condition``."""
    with np.load(run.directory / f'eval_{condition}.npz') as series:
        return int(series['distance_m'].shape[0])


def per_seed(exp: ExperimentConfig, runs: list[Run], logs: dict[Path, np.ndarray],
             chosen: dict, condition: str, metric: str) -> list[float]:
    """The metric of each finished seed of the variant with the levels ``chosen``."""
    key = RESULT_KEYS.get(metric)
    values = []
    for run in runs:
        if run.done() and all(level.name == chosen[axis]
                              for axis, level in zip(exp.axes, run.variant)):
            if key is None:
                values.append(_training_tail(logs[run.directory], metric))
            else:
                result = json.loads((run.directory / 'result.json').read_text())
                values.append(result['conditions'][condition][key])
    return values


def contrasts(exp: ExperimentConfig, runs: list[Run], logs: dict[Path, np.ndarray]) -> list[dict]:
    """One row per declared contrast: per-seed means of both sides, Welch's t and p (NaN
    with fewer than two seeds a side), the Holm-adjusted p over the study's contrasts, and
    the verdict on the claim."""
    from scipy import stats
    rows = []
    for c in exp.contrasts:
        a, b = (per_seed(exp, runs, logs, side, c.condition, c.metric) for side in (c.a, c.b))
        a, b = ([v for v in side if np.isfinite(v)] for side in (a, b))
        t, p = (stats.ttest_ind(a, b, equal_var=False) if min(len(a), len(b)) >= 2
                and np.var(a) + np.var(b) > 0 else (float('nan'), float('nan')))
        rows.append({'contrast': c.name, 'metric': c.metric, 'condition': c.condition,
                     'claim': c.claim,
                     'a': ' '.join(c.a.values()), 'b': ' '.join(c.b.values()),
                     'n_a': len(a), 'n_b': len(b),
                     'mean_a': float(np.mean(a)) if a else float('nan'),
                     'mean_b': float(np.mean(b)) if b else float('nan'),
                     't': float(t), 'p': float(p)})
    for row, adjusted in zip(rows, holm([r['p'] for r in rows])):
        row['p_holm'] = adjusted
        row['verdict'] = (verdict(row['claim'], row['mean_a'], row['mean_b'], adjusted)
                          if min(row['n_a'], row['n_b']) > 0 else 'not run')
    return rows


def _training_tail(log: np.ndarray, metric: str) -> float:
    """One of TRAINING_METRICS over the episodes that ended in the last tenth of training."""
    if log.size == 0:
        return float('nan')
    last = log['timesteps'] >= 0.9 * log['timesteps'].max()
    lengths, distances = log['length'][last], log['mean_distance_m'][last]
    if metric == 'train_distance_tw_m':
        return float(np.sum(distances * lengths) / np.sum(lengths))
    if metric == 'train_episode_steps':
        return float(np.mean(lengths))
    return float(np.mean(distances))


def episode_logs(runs: list[Run]) -> dict[Path, np.ndarray]:
    """Each finished run's training episode log, by run folder."""
    from quad_rl.learning.training import read_episode_log
    return {run.directory: read_episode_log(run.directory / 'episodes.csv')
            for run in runs if run.done()}


def write_results(exp: ExperimentConfig, budget_name: str, runs: list[Run],
                  logs: dict[Path, np.ndarray], directory: Path) -> list[Path]:
    """results.csv and results.md (which shows the figures beside the table)."""
    rows = summarize(exp, runs, logs)
    csv_path = directory / 'results.csv'
    write_csv(csv_path, rows)
    written = [csv_path]
    tested = contrasts(exp, runs, logs)
    if tested:
        written.append(directory / 'contrasts.csv')
        write_csv(written[-1], tested)
    budget = exp.budgets[budget_name]
    header = list(exp.axes) + ['condition', 'seeds', 'distance [m]', 'uncrashed [m]',
                               'crash rate', 'rotor speed [rpm]', 'train distance [m]',
                               'time-weighted [m]', 'episode [steps]']
    lines = [f'# {exp.title or exp.name} [{budget_name}]', '',
             f'{budget.steps} training steps per run, {budget.eval_episodes} evaluation '
             'episodes per run and condition; mean ± 95 % CI (Student t) over seeds. '
             'Distance: mean distance to target over the last 5 s of each evaluation '
             'episode (uncrashed: of the episodes that did not crash); train distance: the '
             'mean of the episodes\' mean distances over the last tenth of training (every '
             'episode alike, so short ones count as much as long ones), time-weighted: the '
             'mean distance over all its steps, episode: the mean episode length; '
             'crash rate: crashed of all evaluation episodes of the finished seeds, with its '
             '95 % Wilson interval (episodes counted as independent).',
             '', '| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    for row in rows:
        lines.append('| ' + ' | '.join(
            [row[a] for a in exp.axes]
            + [row['condition'], f'{row["seeds"]}/{row["of"]}',
               _fmt(row['distance_m'], row['distance_m_ci95']),
               _fmt(row['uncrashed_distance_m'], row['uncrashed_distance_m_ci95']),
               f'{row["crashes"]}/{row["episodes"]} [{row["crash_rate_wilson_lo"]:.2f}, '
               f'{row["crash_rate_wilson_hi"]:.2f}]',
               _fmt(row['rotor_rpm'], row['rotor_rpm_ci95'], 0),
               _fmt(row['train_distance_m'], row['train_distance_m_ci95']),
               _fmt(row['train_distance_tw_m'], row['train_distance_tw_m_ci95']),
               _fmt(row['train_episode_steps'], row['train_episode_steps_ci95'], 0)]) + ' |')
    if tested:
        lines += ['', '## Contrasts', '',
                  f'Welch t-test over seeds per contrast, p Holm-adjusted over the '
                  f'{sum(np.isfinite(r["p"]) for r in tested)} of the study\'s {len(tested)} '
                  f'contrasts that have a p at α = {ALPHA:g}: **holds** when the adjusted p is '
                  'under α in the claimed direction, **contradicted** when under α the other '
                  'way, **not shown** otherwise (and with fewer than two seeds a side, no p), '
                  '**not run** while a side has no finished seed.', '',
                  '| contrast | a | b | condition | metric | claim | a (n) | b (n) | p | '
                  'p (Holm) | verdict |', '|' + '---|' * 11]
        for r in tested:
            lines.append(f'| {r["contrast"]} | {r["a"]} | {r["b"]} | {r["condition"]} | '
                         f'{r["metric"]} | a {r["claim"]} than b | '
                         f'{r["mean_a"]:.3f} ({r["n_a"]}) | {r["mean_b"]:.3f} ({r["n_b"]}) | '
                         f'{r["p"]:.3g} | {r["p_holm"]:.3g} | '
                         f'{r["verdict"]} |')
    lines += ['', '![training](training.png)', '', '![evaluation](evaluation.png)', '']
    md_path = directory / 'results.md'
    write_atomically(md_path, lambda tmp: Path(tmp).write_text('\n'.join(lines)))
    return written + [md_path]
