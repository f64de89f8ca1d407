"""Benchmark: training throughput per way of running the envs, as ratios to one in-process env
measured in the same run (interleaved rounds, medians), with the load average.

    python bench/bench_training.py [--env-steps 3000] [--ppo-steps 8192] [--rounds 3]
                                   [--recipes env 'ppo defaults' 'ppo shipped'] [--fleets]
                                   [--cases KIND:N[:K] ...]

after ``source tools/setup.sh``."""

import argparse

from quad_rl.ros.training_bench import RECIPES, parse_case, run_training_benchmarks

if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env-steps', type=int, default=3000, help='env steps per case')
    parser.add_argument('--ppo-steps', type=int, default=8192, help='PPO steps per case')
    parser.add_argument('--rounds', type=int, default=3, help='interleaved rounds')
    parser.add_argument('--recipes', nargs='+', default=list(RECIPES), choices=RECIPES)
    parser.add_argument('--fleets', action='store_true',
                        help='also the fleet layouts (F x K vehicles, F in 1, 2 and K in 1, 4, 8, '
                        '16) and in-process envs of the same vehicle counts')
    parser.add_argument('--cases', nargs='+', metavar='KIND:N[:K]',
                        help='only these cases after one in-process env (the reference): KIND '
                        'in-process, subprocess, composed or processes, N envs, K vehicles per '
                        'fleet (e.g. processes:4:4 is one fleet of 4)')
    args = parser.parse_args()
    try:
        cases = [parse_case(c) for c in args.cases or []]
    except ValueError as exc:
        parser.error(str(exc))
    run_training_benchmarks(args.env_steps, args.ppo_steps, args.rounds, args.recipes,
                            args.fleets, cases)
