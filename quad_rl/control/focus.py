"""Where the reward's weights go: each weighing mode of the Multi-PID reward on a fixed set of
trajectories (hovering, drifting, recovering, disturbed), measured per step as the weight on
the evaluator that is doing worst (the lowest Q), the entropy of the weights and, per
trajectory, the correlation of the reward with mean_pid's. ``quad-rl focus``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from quad_rl.config import ConfigError, require
from quad_rl.files import write_atomically, write_csv
from quad_rl.control.reward import (DISAGREE_Q, NUM_EVALUATORS, MultiPidReward, RewardConfig,
                                    weight_focus)

TRAJECTORIES_FILE = 'assets/focus_trajectories.npz'
# Seeds of the flown trajectories' starts and disturbances: used by nothing else.
FIRST_SEED = 40000
# Learned mode is measured after this many passes of online learning over the set.
LEARNED_PASSES = 10
# (name, label, reward parameters): every mode that weighs the evaluators, the attention both
# as the paper writes it (Q tokens, seeded) and as the variant that can attend.
VARIANTS = (
    ('mean_pid', 'mean_pid', {'mode': 'mean_pid'}),
    ('softmin', 'softmin (tau 0.5)', {'mode': 'softmin'}),
    ('frozen', 'frozen, q tokens', {'mode': 'frozen'}),
    ('frozen_focused', 'frozen, pid_terms, focus 2',
     {'mode': 'frozen', 'attention_tokens': 'pid_terms', 'attention_focus': 2.0}),
    ('learned', 'learned, q tokens', {'mode': 'learned'}),
    ('learned_focused', 'learned, pid_terms, focus 2',
     {'mode': 'learned', 'attention_tokens': 'pid_terms', 'attention_focus': 2.0}),
)


def make_trajectories() -> dict[str, np.ndarray]:
    """The set, positions (steps, 3) in m at the control rate, 8 s each: the cascaded PID
    hovering (from 4 cm off), recovering (from 0.37 m off), and under moderate Dryden
    turbulence with its gust (from 0.14 m off), each flown in process; and a drift away from
    the target at 0.08 m/s with 1 mm of noise per step (kinematic, no controller)."""
    from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig
    from quad_rl.control.pid_control import CascadedPid, PidConfig
    from quad_rl.learning.robustness import CONDITIONS, rotor_speed_task
    task = HoverTaskConfig()
    dryden = dict(CONDITIONS)['dryden_moderate_gust']
    flown = {}
    target = np.asarray(task.target_position_m, dtype=float)
    # The disturbed flight's seed is one whose turbulence the PID rides out for all 8 s.
    for seed, name, offset, disturbance in (
            (FIRST_SEED, 'hovering', [0.03, -0.02, 0.02], None),
            (FIRST_SEED + 1, 'recovering', [0.3, -0.2, -0.1], None),
            (FIRST_SEED + 12, 'disturbed', [0.1, 0.1, 0.0], dryden)):
        env = HoverEnv(task, disturbance=disturbance)
        env.task = rotor_speed_task(env.task)
        pid = CascadedPid(PidConfig(target_position_m=list(target)), env.sim.cfg)
        pid.reset()
        env.reset(seed=seed)  # seeds the disturbance; the start is set next
        env.sim.reset(seed=seed, position_m=target + offset)
        positions = [env.sim.state.position_m.copy()]
        for _ in range(env.task.max_steps):
            _, _, terminated, _, _ = env.step(pid.compute(env.sim.state))
            positions.append(env.sim.state.position_m.copy())
            if terminated:
                break
        env.close()
        flown[name] = np.array(positions)
    rng = np.random.default_rng(FIRST_SEED + 2)
    steps = len(flown['hovering'])
    direction = np.array([0.6, 0.8, 0.0])
    t = np.arange(steps) / 30.0
    drift = (target + np.outer(0.08 * t, direction)
             + np.cumsum(rng.normal(0.0, 0.001, (steps, 3)), axis=0))
    return {'hovering': flown['hovering'], 'drifting': drift,
            'recovering': flown['recovering'], 'disturbed': flown['disturbed']}


def load_trajectories() -> dict[str, np.ndarray]:
    """The shipped set (quad_rl/assets/focus_trajectories.npz, make_trajectories' output)."""
    from importlib import resources
    with resources.files('quad_rl').joinpath(TRAJECTORIES_FILE).open('rb') as f, \
            np.load(f) as data:
        return {name: data[name] for name in data.files}


def weigh(params: dict, seed: int, trajectories: dict[str, np.ndarray]) -> dict[str, dict]:
    """One variant's per-step series on each trajectory: weights (steps, 5), Q values, reward
    and mean_pid's reward. Learned mode first learns online over LEARNED_PASSES passes of the
    whole set, and is measured on one more with its weights frozen there."""
    reward = MultiPidReward(RewardConfig(seed=seed, **params))
    if reward.learner is not None:
        for _ in range(LEARNED_PASSES):
            for positions in trajectories.values():
                reward.reset()
                for p in positions:
                    reward.step(p)
        reward.reset()
        reward.learner = None  # measured as it stands after the passes
    series = {}
    for name, positions in trajectories.items():
        reward.reset()
        out = [reward.step(p) for p in positions]
        q = np.array([o.q_values for o in out])
        series[name] = {'weights': np.array([o.weights for o in out]), 'q': q,
                        'reward': np.array([o.reward for o in out]), 'mean_pid': q.mean(axis=1)}
    return series


def summarize(series: dict) -> dict:
    """A trajectory's focus statistics from weigh()'s series."""
    w = series['weights']
    worst, disagree, entropy = weight_focus(w, series['q'])
    reward, mean_pid = series['reward'], series['mean_pid']
    corr = (float(np.corrcoef(reward, mean_pid)[0, 1])
            if np.std(reward) > 0 and np.std(mean_pid) > 0 else float('nan'))
    return {'steps': len(w), 'disagree_steps': int(disagree.sum()),
            'worst_weight': float(np.mean(worst)),
            'worst_weight_disagree': float(np.mean(worst[disagree])) if disagree.any()
            else float('nan'),
            'entropy_nats': float(np.mean(entropy)), 'corr_mean_pid': corr}


def measure(seeds, trajectories: dict[str, np.ndarray], variants=VARIANTS,
            progress: bool = True) -> tuple[list[dict], dict]:
    """(rows of every variant, seed and trajectory; seed seeds[0]'s series per variant, for
    the figure)."""
    from tqdm import tqdm
    rows, shown = [], {}
    bar = tqdm(total=len(variants) * len(seeds), unit='variant', disable=not progress)
    for name, label, params in variants:
        # Without attention a mode's weights do not depend on the seed: measured once.
        for seed in seeds if params['mode'] in ('frozen', 'learned') else seeds[:1]:
            series = weigh(params, seed, trajectories)
            shown.setdefault(name, series)
            rows += [{'variant': name, 'label': label, 'seed': seed, 'trajectory': t,
                      **summarize(s)} for t, s in series.items()]
            bar.update(1)
    bar.close()
    return rows, shown


def write(rows: list[dict], shown: dict, out: Path) -> list[Path]:
    """focus.csv, focus.md (per variant and trajectory, means over seeds) and focus.png."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / 'focus.csv'
    write_csv(csv_path, rows)  # quotes the labels' commas
    trajectories = list(dict.fromkeys(r['trajectory'] for r in rows))
    lines = ['# Focus of the reward weights', '',
             f'Per variant and trajectory, the mean over attention seeds of: the mean weight '
             f'on the worst evaluator (lowest Q) at the steps where the Q values span more '
             f'than {DISAGREE_Q:g} (1/{NUM_EVALUATORS} = {1 / NUM_EVALUATORS:.2f} is the '
             'mean\'s; the share of such steps in brackets), the mean entropy of the weights '
             f'(ln {NUM_EVALUATORS} = {np.log(NUM_EVALUATORS):.2f} nats when all are equal) '
             'and the correlation of the reward with mean_pid\'s over the trajectory. Learned '
             f'modes after {LEARNED_PASSES} passes of online learning over the set.', '',
             '| variant | seeds | ' + ' | '.join(trajectories) + ' |',
             '|---|---|' + '---|' * len(trajectories)]
    for name, label in dict.fromkeys((r['variant'], r['label']) for r in rows):
        cells = []
        mine = [r for r in rows if r['variant'] == name]
        for t in trajectories:
            at = [r for r in mine if r['trajectory'] == t]
            share = at[0]['disagree_steps'] / at[0]['steps']
            worst = np.mean([r['worst_weight_disagree'] for r in at])
            cells.append((f'worst {worst:.2f} ' if share else 'worst — ')
                         + f'({share:.0%}), H {np.mean([r["entropy_nats"] for r in at]):.2f}, '
                         f'r {np.mean([r["corr_mean_pid"] for r in at]):.3f}')
        seeds = len({r['seed'] for r in mine})
        lines.append(f'| {label} | {seeds} | ' + ' | '.join(cells) + ' |')
    lines += ['', '![focus](focus.png)', '']
    md_path = out / 'focus.md'
    write_atomically(md_path, lambda tmp: Path(tmp).write_text('\n'.join(lines)))
    png_path = out / 'focus.png'
    _plot(shown, png_path)
    return [csv_path, md_path, png_path]


def _plot(shown: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    labels = {name: label for name, label, _ in VARIANTS}
    trajectories = list(next(iter(shown.values())))
    fig, axes = plt.subplots(len(shown), len(trajectories), sharex=True, sharey=True,
                             figsize=(3.0 * len(trajectories), 1.6 * len(shown) + 0.8),
                             constrained_layout=True, squeeze=False)
    for i, (name, series) in enumerate(shown.items()):
        for j, t in enumerate(trajectories):
            ax, s = axes[i, j], series[t]
            time = np.arange(len(s['q'])) / 30.0
            worst, disagree, _ = weight_focus(s['weights'], s['q'])
            ax.fill_between(time, 0, 1, where=disagree, color='0.9', lw=0,
                            label=f'Q spread > {DISAGREE_Q:g}')
            ax.plot(time, worst, color='tab:red', lw=1, label='weight on the worst')
            ax.axhline(1 / NUM_EVALUATORS, color='0.4', ls=':', lw=0.8, label='1/5')
            ax.set_ylim(0, 1)
            if i == 0:
                ax.set_title(t, fontsize=9)
            if j == 0:
                ax.set_ylabel(labels[name], fontsize=7)
            if i == len(shown) - 1:
                ax.set_xlabel('time [s]', fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=6, loc='upper right')
    fig.suptitle('weight on the worst evaluator per step (attention seed 0)', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='quad-rl focus', description='Measure where each weighing mode of the reward '
        'puts its weights on the shipped trajectories (hovering, drifting, recovering, '
        'disturbed); write a CSV, a Markdown table and a figure.')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3, 4],
                        help='attention seeds of the frozen and learned modes (default 0-4)')
    parser.add_argument('--out', default='runs/focus', help='output folder (default: '
                        'runs/focus)')
    args = parser.parse_args(argv)
    try:
        for seed in args.seeds:
            require(seed >= 0, 'seeds', seed, 'integers >= 0')
        import torch
        torch.set_num_threads(1)  # five-token attention: threads only add overhead
        rows, shown = measure(args.seeds, load_trajectories())
        files = write(rows, shown, Path(args.out))
    except ConfigError as exc:
        print(f'quad-rl focus: error: {exc}', file=sys.stderr)
        return 2
    print('wrote ' + ', '.join(map(str, files)))
    return 0
