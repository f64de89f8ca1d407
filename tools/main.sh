#!/usr/bin/env bash
# The main job: set everything up, then a short PPO training run over the real ROS 2 graph
# (simulator and reward node as their own processes) that ends with an evaluation on held-out
# seeds: runs/main/<run>/eval.png, eval.json, final.zip. Extra arguments go to quad-rl train.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
quad-rl train --graph processes --steps "${QUAD_RL_MAIN_STEPS:-30000}" --out runs/main "$@"
