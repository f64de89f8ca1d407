"""Benchmark: training throughput per way of running the envs, as ratios to one in-process env
measured in the same run (interleaved rounds, medians), with the load average.

    python bench/bench_training.py [--env-steps 3000] [--ppo-steps 8192] [--rounds 3]
                                   [--recipes env 'ppo defaults' 'ppo shipped'] [--fleets]

after ``source tools/setup.sh``."""

import argparse

from quad_rl.ros.training_bench import RECIPES, run_training_benchmarks

if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env-steps', type=int, default=3000, help='env steps per case')
    parser.add_argument('--ppo-steps', type=int, default=8192, help='PPO steps per case')
    parser.add_argument('--rounds', type=int, default=3, help='interleaved rounds')
    parser.add_argument('--recipes', nargs='+', default=list(RECIPES), choices=RECIPES)
    parser.add_argument('--fleets', action='store_true',
                        help='also the fleet layouts (F x K vehicles, F in 1, 2 and K in 1, 4, 8, '
                        '16) and in-process envs of the same vehicle counts')
    args = parser.parse_args()
    run_training_benchmarks(args.env_steps, args.ppo_steps, args.rounds, args.recipes,
                            args.fleets)
