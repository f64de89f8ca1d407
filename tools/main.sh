#!/usr/bin/env bash
# The main job: set everything up, then train the shipped recipe with PPO over the real ROS 2
# graph (its 4 envs as one fleet: a simulator and a reward node process that step the 4
# vehicles on one message per hop, the fastest layout measured, docs/benchmarks.md) until the
# policy hovers (under 5 cm on the 20 held-out starts, no crash; at most 400 000 steps),
# recording a bag, and end with an evaluation: runs/main/<run>/eval.png, eval.json,
# evals.csv, final.zip, bags/. QUAD_RL_MAIN_STEPS=N caps the steps lower, for a quick look.
# Extra arguments go to quad-rl train.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
steps=()
if [ -n "${QUAD_RL_MAIN_STEPS:-}" ]; then steps=(--steps "$QUAD_RL_MAIN_STEPS"); fi
start=$(date +%s)
quad-rl train --graph processes --fleet-size 4 "${steps[@]}" --out runs/main "$@"
echo "main job: $(( $(date +%s) - start )) s wall in all"
