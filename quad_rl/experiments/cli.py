"""``quad-rl experiment``: run a study (or list its runs), or, with ``--job``, one of its runs
in the child process the runner starts."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from quad_rl.config import ConfigError, require


def main(argv=None, vec_env_factory=None) -> int:
    """``quad-rl experiment``; ``vec_env_factory`` makes a run's envs (the command line
    passes one that builds the ROS side's for a graph run)."""
    parser = argparse.ArgumentParser(
        prog='quad-rl experiment', description='Run one of the paper\'s studies: every run of '
        'its grid (resumable), then results.md/csv and the figures.')
    parser.add_argument('config', nargs='?', help='experiment YAML, or the name of one under '
                        'config/experiments/ (e.g. fig5_6_learning_rates)')
    parser.add_argument('--budget', help='a budget named in the config (default: its '
                        'default_budget, a reduced one)')
    parser.add_argument('--jobs', type=int,
                        help='runs at a time (default: the core count; with --backend ray, '
                        "the cluster's CPUs)")
    parser.add_argument('--backend', choices=('local', 'ray'), default='local',
                        help='where the runs go: local, child processes on this host '
                        '(default); ray, Ray tasks on a local Ray instance or the cluster at '
                        '--address (the study folder must be at the same path on every node)')
    parser.add_argument('--address', help='with --backend ray: the Ray cluster to use, '
                        "e.g. 10.0.0.1:6379 or auto (default: start a local instance)")
    parser.add_argument('--out', default='runs/experiments',
                        help='output root (default: runs/experiments)')
    parser.add_argument('--only', nargs='+', metavar='AXIS=LEVEL[,LEVEL...]', default=[],
                        help='run only the variants with these levels (e.g. '
                        'reward=mean,focused termination=clipped), in the same run folders '
                        'as the whole grid; the results still cover the whole grid and say '
                        'which runs finished')
    parser.add_argument('--dry-run', action='store_true',
                        help='list the runs in the order they run, and what is left; run nothing')
    parser.add_argument('--job', help=argparse.SUPPRESS)  # one run, in a child process
    args = parser.parse_args(argv)
    # Only now: the grid's modules import torch and the simulator (--help must not wait).
    from quad_rl.experiments.plan import (in_run_order, load_experiment, plan, select,
                                          shipped_names)
    from quad_rl.experiments.runner import RUN_DOMAINS, run_experiment, run_job
    if args.job:
        return run_job(Path(args.job), vec_env_factory)
    try:
        if not args.config:
            raise ConfigError('config is missing: expected an experiment YAML or one of '
                              + ', '.join(shipped_names()))
        require(args.jobs is None or args.jobs > 0, 'jobs', args.jobs, 'an integer > 0')
        require(args.address is None or args.backend == 'ray', 'address', args.address,
                'only with --backend ray')
        exp = load_experiment(args.config)
        budget = args.budget or exp.default_budget
        if args.dry_run:
            runs = in_run_order(select(exp, plan(exp, budget, Path(args.out)), args.only))
            for run in runs:
                print(f'{"done" if run.done() else "todo"}  {run.directory}')
            b = exp.budgets[budget]
            print(f'{len(runs)} runs x {b.steps} steps = {len(runs) * b.steps} training steps, '
                  f'{len(runs) * len(exp.evaluations) * b.eval_episodes} evaluation episodes')
            return 0
        if args.backend == 'local':
            print(f'quad-rl experiment: each run on a ROS 2 domain of its own in '
                  f'{RUN_DOMAINS.start}..{RUN_DOMAINS.stop - 1} (its job.log names it)',
                  flush=True)
        return run_experiment(exp, budget, Path(args.out), args.jobs, backend=args.backend,
                              address=args.address, only=args.only)
    except ConfigError as exc:
        print(f'quad-rl experiment: error: {exc}', file=sys.stderr)
        return 2
