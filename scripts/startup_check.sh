#!/usr/bin/env bash
# Start-up check: every built-in controller through run_testbench.sh, --runs K
# times each beside --load N busy processes (default 5 and 2, as a CI gate
# would); exit 1 unless every run has all its events, numbered 0..N-1.
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m emv_bringup.startup_check "$@"
