"""Soak benchmark (not a test): a long run of control steps over the composed graph, sampling
steps/s and the resident memory (VmRSS of this process, which holds every node) about every
10 s, to show that neither drifts.

    python bench/bench_soak.py [--steps 1000000] [--csv runs/soak/soak.csv] [--png docs/soak.png]

after ``source tools/setup.sh``. The policy is fixed and cheap (the hover action plus Gaussian
noise of 0.1, clipped to [-1, 1]), episodes reset automatically when they end (8 s time limit or
a crash), and the figures are printed at the end: mean steps/s, and the RSS after the warm-up
(the first sample after --warmup of the steps) with its min/max and largest deviation in %.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

COLUMNS = ('steps', 'wall_s', 'steps_per_s', 'rss_mib', 'episodes')


def rss_mib() -> float:
    """Resident set size of this process, MiB (/proc/self/status VmRSS)."""
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError('no VmRSS in /proc/self/status')


def soak(steps: int, sample_s: float, seed: int, noise: float, reward_mode: str,
         progress: bool = True) -> list[dict]:
    from tqdm import tqdm

    from quad_rl.processes import apply_ros_environment
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    from quad_rl.control.reward import RewardConfig

    apply_ros_environment()
    env = LockstepHoverEnv(reward=RewardConfig(mode=reward_mode), mode='composed',
                           namespace='/soak')
    rng = np.random.default_rng(seed)
    samples: list[dict] = []
    episodes = 0
    try:
        env.reset(seed=seed)
        start = last_t = time.perf_counter()
        last_steps = 0
        samples.append(dict(steps=0, wall_s=0.0, steps_per_s=float('nan'), rss_mib=rss_mib(),
                            episodes=0))
        with tqdm(total=steps, unit='step', disable=not progress, mininterval=1.0,
                  smoothing=0.05) as bar:
            for done in range(1, steps + 1):
                action = np.clip(rng.normal(0.0, noise, 4), -1.0, 1.0).astype(np.float32)
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    episodes += 1
                    env.reset()
                now = time.perf_counter()
                if now - last_t >= sample_s or done == steps:
                    samples.append(dict(steps=done, wall_s=now - start,
                                        steps_per_s=(done - last_steps) / (now - last_t),
                                        rss_mib=rss_mib(), episodes=episodes))
                    bar.update(done - last_steps)
                    bar.set_postfix(refresh=False, rss=f'{samples[-1]["rss_mib"]:.0f}MiB',
                                    episodes=episodes)
                    last_t, last_steps = now, done
    finally:
        env.close()
    return samples


def summarize(samples: list[dict], warmup: float, tolerance_pct: float) -> dict:
    total = samples[-1]
    after = [s for s in samples if s['steps'] >= warmup * total['steps']]
    warm = after[0]['rss_mib']
    rss = np.array([s['rss_mib'] for s in after])
    deviation = float(np.max(np.abs(rss - warm)) / warm * 100.0)
    return {'steps': total['steps'], 'wall_s': total['wall_s'], 'episodes': total['episodes'],
            'mean_steps_per_s': total['steps'] / total['wall_s'],
            'rss_start_mib': samples[0]['rss_mib'], 'rss_warm_mib': warm,
            'rss_warm_at_steps': after[0]['steps'], 'rss_min_mib': float(rss.min()),
            'rss_max_mib': float(rss.max()), 'rss_final_mib': float(rss[-1]),
            'rss_max_deviation_pct': deviation, 'within': deviation <= tolerance_pct,
            'tolerance_pct': tolerance_pct}


def write_csv(samples: list[dict], path: Path) -> None:
    from quad_rl.files import write_atomically

    def write(tmp):
        with open(tmp, 'w', newline='') as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(samples)
    write_atomically(path, write)


def plot(samples: list[dict], summary: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from quad_rl.files import write_atomically

    steps = np.array([s['steps'] for s in samples])
    fig, (ax_rate, ax_rss) = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5),
                                          constrained_layout=True)
    ax_rate.plot(steps[1:], [s['steps_per_s'] for s in samples[1:]], lw=1)
    ax_rate.axhline(summary['mean_steps_per_s'], color='k', ls='--', lw=1,
                    label=f'mean {summary["mean_steps_per_s"]:.0f} steps/s')
    ax_rate.set_ylabel('control steps/s (per ~10 s)')
    ax_rate.set_ylim(bottom=0)
    ax_rate.legend(loc='lower right')
    ax_rate.grid(alpha=0.3)
    warm, tol = summary['rss_warm_mib'], summary['tolerance_pct'] / 100.0
    ax_rss.plot(steps, [s['rss_mib'] for s in samples], lw=1, color='tab:green')
    ax_rss.axvline(summary['rss_warm_at_steps'], color='0.5', ls=':', lw=1,
                   label='end of warm-up')
    ax_rss.axhspan(warm * (1 - tol), warm * (1 + tol), color='tab:green', alpha=0.1,
                   label=f'warm-up RSS ±{summary["tolerance_pct"]:g} %')
    ax_rss.set_ylabel('RSS [MiB]')
    ax_rss.set_xlabel('control steps')
    ax_rss.set_ylim(min(warm * (1 - 1.5 * tol), summary['rss_min_mib']),
                    max(warm * (1 + 1.5 * tol), summary['rss_max_mib']))
    ax_rss.legend(loc='lower right')
    ax_rss.grid(alpha=0.3)
    ax_rate.set_title(f'Soak: {summary["steps"]} control steps over the composed graph, '
                      f'{summary["episodes"]} episodes in {summary["wall_s"] / 60:.1f} min\n'
                      f'RSS after warm-up {summary["rss_warm_mib"]:.1f} MiB, max deviation '
                      f'{summary["rss_max_deviation_pct"]:.2f} %', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=1_000_000)
    parser.add_argument('--sample-s', type=float, default=10.0,
                        help='seconds between samples (default 10)')
    parser.add_argument('--warmup', type=float, default=0.1,
                        help='fraction of the steps before the reference RSS (default 0.1)')
    parser.add_argument('--tolerance', type=float, default=10.0,
                        help='allowed RSS deviation from the warm-up value, %% (default 10)')
    parser.add_argument('--noise', type=float, default=0.1, help='action noise σ')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--reward-mode', default='env', help='reward node mode (default env)')
    parser.add_argument('--csv', type=Path, default=Path('runs/soak/soak.csv'))
    parser.add_argument('--png', type=Path, default=Path('docs/soak.png'))
    parser.add_argument('--no-progress', action='store_true')
    parser.add_argument('--from-csv', type=Path, metavar='CSV',
                        help='do not run: summarize and plot the samples of an earlier run')
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f'--steps {args.steps} is invalid: expected an integer >= 1')
    if args.from_csv:
        with open(args.from_csv, newline='') as f:
            samples = [{k: (int(v) if k in ('steps', 'episodes') else float(v))
                        for k, v in row.items()} for row in csv.DictReader(f)]
    else:
        samples = soak(args.steps, args.sample_s, args.seed, args.noise, args.reward_mode,
                       progress=not args.no_progress)
    summary = summarize(samples, args.warmup, args.tolerance)
    if not args.from_csv:
        write_csv(samples, args.csv)
    plot(samples, summary, args.png)
    s = summary
    print(f'{s["steps"]} steps, {s["episodes"]} episodes in {s["wall_s"]:.0f} s: mean '
          f'{s["mean_steps_per_s"]:.0f} steps/s')
    print(f'RSS {s["rss_start_mib"]:.1f} MiB at start, {s["rss_warm_mib"]:.1f} MiB after '
          f'warm-up ({s["rss_warm_at_steps"]} steps), then min {s["rss_min_mib"]:.1f} / max '
          f'{s["rss_max_mib"]:.1f} / final {s["rss_final_mib"]:.1f} MiB: max deviation '
          f'{s["rss_max_deviation_pct"]:.2f} % -> '
          + ('within' if s['within'] else 'OUTSIDE') + f' ±{s["tolerance_pct"]:g} %')
    print(f'wrote {args.png}' if args.from_csv else f'wrote {args.csv} and {args.png}')
    return 0 if s['within'] else 1


if __name__ == '__main__':
    sys.exit(main())
