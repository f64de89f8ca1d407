#!/usr/bin/env bash
# The test command: set everything up, run the whole suite with colcon test, and exit non-zero
# when any test fails (colcon test alone exits 0 on failures, docs/design.md §6).
# Extra arguments go to pytest, e.g. tools/test.sh -m "not slow".
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
pytest_args=("$@")
colcon test --packages-select quad_rl --return-code-on-test-failure \
  --event-handlers console_direct+ --pytest-args -q -p no:cacheprovider "${pytest_args[@]}"
colcon test-result --verbose
