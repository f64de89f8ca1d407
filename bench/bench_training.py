"""Benchmark: env steps/s and PPO training steps/s, in process, composed and multi-process,
as ratios to in-process (one run). ``python bench/bench_training.py [steps]`` after
``source tools/setup.sh``."""

import sys

from quad_rl.ros.bench import run_training_benchmarks

if __name__ == '__main__':
    run_training_benchmarks(int(sys.argv[1]) if len(sys.argv) > 1 else 4096)
