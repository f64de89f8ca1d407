"""Benchmark: control steps/s of the core, the in-process env and the ROS graph.

Run after the set-up (tools/setup.sh): ``python bench/bench_steps.py [steps]`` or
``quad-rl bench --steps N``.
"""

import sys

from quad_rl.ros.bench import run_benchmarks

if __name__ == '__main__':
    run_benchmarks(int(sys.argv[1]) if len(sys.argv) > 1 else 3000)
