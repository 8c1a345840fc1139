#!/usr/bin/env bash
# Every speed figure of the bench in one table (benchmarks/run_all.py): sets up
# the environment, then runs it.  A few minutes on 2 cores; not part of the
# test suite.  Arguments go to run_all.py, e.g. --json out/benchmarks/mine.json
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup.sh" -q
# env.sh is not written for nounset
set +u
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
cd "$root"
exec python benchmarks/run_all.py "$@"
