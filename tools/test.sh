#!/usr/bin/env bash
# The test command: set everything up, run the whole suite with colcon test, and exit non-zero
# when any test fails (colcon test alone exits 0 on failures, docs/design.md §6).
# Two pytest-xdist workers, one per core: most tests wait on processes and discovery, so the
# second core was idle (12 min serial, 9 min with two; the namespace-host tests share one
# worker, test/conftest.py). Extra arguments go to pytest after these, e.g.
# tools/test.sh -m "not slow", or -n 0 to run serially.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
pytest_args=("$@")
colcon test --packages-select quad_rl --return-code-on-test-failure \
  --event-handlers console_direct+ --pytest-args -q -p no:cacheprovider -n 2 --dist loadgroup \
  "${pytest_args[@]}"
colcon test-result --verbose
