#!/usr/bin/env bash
# Set-up shared by the two README commands; source it. Creates .venv with the pinned packages
# (again only when requirements.txt changes), builds the package with colcon, and sources the
# result. The second time it only re-runs the (seconds-long) colcon build.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PYTHON="${QUAD_RL_PYTHON:-$(command -v python3.11 || command -v python3)}"
want="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.requirements.sha256" 2>/dev/null)" != "$want" ]; then
  echo "[setup] creating $VENV with the pinned packages (one-off, about a minute)"
  rm -rf "$VENV"
  "$PYTHON" -m venv "$VENV"
  # setuptools < 80: with 80+ colcon --symlink-install copies and colcon test finds no tests.
  # torch before everything else, so nothing pulls a CUDA build (docs/design.md §6).
  "$VENV/bin/pip" install -q --disable-pip-version-check "setuptools==79.0.1" "wheel==0.48.0"
  "$VENV/bin/pip" install -q --disable-pip-version-check "torch==2.13.0"
  "$VENV/bin/pip" install -q --disable-pip-version-check -r requirements.txt
  # The peer in bench/bench_pyflyt.py: PyFlyt declares numpy<2 but runs on the pinned 2.4.6,
  # so it goes in without its dependencies (pinned above).
  "$VENV/bin/pip" install -q --disable-pip-version-check --no-deps "PyFlyt==0.29.0"
  echo "$want" > "$VENV/.requirements.sha256"
fi
set +u
# shellcheck disable=SC1091
. "$VENV/bin/activate"
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
mkdir -p "$ROOT/log"
colcon build --symlink-install --event-handlers console_cohesion- summary- \
  > "$ROOT/log/colcon-build.txt" 2>&1 || { cat "$ROOT/log/colcon-build.txt"; exit 1; }
set +u
# shellcheck disable=SC1091
. "$ROOT/install/setup.bash"
set -u
# ament_index lookups of the message packages need the venv prefix too (docs/design.md §6).
export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$VENV"
export PATH="$ROOT/install/quad_rl/lib/quad_rl:$PATH"
