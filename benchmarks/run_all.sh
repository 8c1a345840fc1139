#!/usr/bin/env bash
# Every speed figure of the bench in one table (benchmarks/run_all.py), a few
# minutes on 2 cores; not part of the test suite.  Arguments go to run_all.py,
# e.g. --json out/benchmarks/mine.json
exec "$(dirname "${BASH_SOURCE[0]}")/../scripts/with_env.sh" python benchmarks/run_all.py "$@"
