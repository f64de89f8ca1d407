#!/usr/bin/env bash
# The main job: set everything up, then fly the PID controller against the simulator over real
# ROS 2 topics (two processes) and write runs/fly/flight.png and flight.csv.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
quad-rl fly --out runs/fly "$@"
