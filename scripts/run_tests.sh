#!/usr/bin/env bash
# The whole test suite from a fresh checkout: sets up what it needs, then pytest.
# Extra arguments go to pytest (e.g. scripts/run_tests.sh -k plant -x).
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m pytest tests "$@"
