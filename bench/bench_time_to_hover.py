"""Benchmark: wall-clock time to hover. Trains the shipped recipe (config/train_hover.yaml: it
evaluates in process on the 20 held-out starts every eval_every_steps and stops at the first
evaluation under stop_distance_m with no crash) over the processes graph and in process, one
after the other, and plots distance against training wall-clock for both (evaluations left
out of the clock). Writes runs/time_to_hover/ and docs/time_to_hover.png.

    nice -n 5 python bench/bench_time_to_hover.py [--graphs processes in-process]
                                                  [--fleet-size K]

after ``source tools/setup.sh``; nothing else should run beside it."""

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from quad_rl.files import write_atomically
from quad_rl.paths import config_dir
from quad_rl.processes import apply_ros_environment
from quad_rl.ros.lockstep_env import graph_vec_env
from quad_rl.learning.train_config import load_train_config
from quad_rl.learning.training import train


def run(graph: str, out: Path, fleet: int = 0) -> tuple[Path, float, tuple[float, float]]:
    """(run folder, wall s in all, load average before and after) of one training run; over
    the graph, fleets of ``fleet`` vehicles when it is not 0."""
    cfg = dataclasses.replace(load_train_config(config_dir() / 'train_hover.yaml'),
                              graph=graph, fleet_size=0 if graph == 'in-process' else fleet)
    load = os.getloadavg()[0]
    started = time.monotonic()
    run_dir = train(cfg, out / label(graph, fleet), vec_env_factory=None
                    if graph == 'in-process' else graph_vec_env)
    return run_dir, time.monotonic() - started, (load, os.getloadavg()[0])


def label(graph: str, fleet: int) -> str:
    return f'{graph}, fleets of {fleet}' if fleet and graph != 'in-process' else graph


def plot(runs: dict, path: Path, stop_m: float) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for graph, (run_dir, _, load) in runs.items():
        evals = np.genfromtxt(run_dir / 'evals.csv', delimiter=',', names=True, ndmin=1)
        ax.plot(evals['train_wall_s'], evals['mean_distance_last_5s_m'], 'o-',
                label=f'{graph}: {int(evals["timesteps"][-1])} steps, '
                      f'{evals["train_wall_s"][-1]:.0f} s (load {load[0]:.1f} -> '
                      f'{load[1]:.1f})')
    ax.axhline(stop_m, color='k', ls='--', lw=1, label=f'{stop_m * 100:g} cm')
    ax.set_yscale('log')
    ax.set_xlabel('training wall-clock [s] (evaluations left out)')
    ax.set_ylabel('mean distance over the last 5 s [m]\n(20 held-out starts)')
    ax.set_title('time to hover: the shipped recipe on this 2-core machine')
    ax.legend()
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, format='png'))
    plt.close(fig)


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--graphs', nargs='+', default=['processes', 'in-process'],
                        choices=['processes', 'composed', 'in-process'])
    parser.add_argument('--fleet-size', type=int, default=0,
                        help='over the graph, fleets of K vehicles (0: one node set per env)')
    parser.add_argument('--out', default='runs/time_to_hover')
    parser.add_argument('--png', default='docs/time_to_hover.png')
    args = parser.parse_args()
    apply_ros_environment()
    runs = {}
    for graph in args.graphs:
        name = label(graph, args.fleet_size)
        runs[name] = run_dir, wall, load = run(graph, Path(args.out), args.fleet_size)
        evals = np.genfromtxt(run_dir / 'evals.csv', delimiter=',', names=True, ndmin=1)
        print(f'{name}: {int(evals["timesteps"][-1])} steps, {evals["train_wall_s"][-1]:.0f} s '
              f'of training ({wall:.0f} s wall in all), last evaluation '
              f'{evals["mean_distance_last_5s_m"][-1]:.4f} m, {int(evals["crashes"][-1])} '
              f'crashes; load average {load[0]:.2f} before, {load[1]:.2f} after')
    stop = load_train_config(config_dir() / 'train_hover.yaml').stop_distance_m
    plot(runs, Path(args.png), stop)
    print(f'wrote {args.png}')
