#!/usr/bin/env bash
# The whole test suite from a fresh checkout: sets up what it needs, then pytest.
# Extra arguments go to pytest (e.g. scripts/run_tests.sh -k plant -x).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup.sh" -q
set +u   # colcon's setup.bash reads unset variables
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
cd "$root"
exec python -m pytest tests "$@"
