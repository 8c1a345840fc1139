#!/usr/bin/env bash
# Run a command in the project's environment from a fresh checkout: sets up
# the venv and workspace (quietly fast when nothing changed), sources them,
# runs from the checkout's root.  e.g. scripts/with_env.sh python -m pytest tests
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup.sh" -q
set +u   # colcon's setup.bash reads unset variables
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
cd "$root"
exec "$@"
