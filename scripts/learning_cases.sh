#!/usr/bin/env bash
# Issue 4's learning cases with both ILC settings through the node graph:
# per-cycle tables, learning curves and docs/cases/README.md (about 7 min).
# Arguments go to learning_cases, e.g. scripts/learning_cases.sh --cases case1
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup.sh" -q
set +u   # colcon's setup.bash reads unset variables
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
cd "$root"
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( (RANDOM % 150) + 1 ))}
exec python -m emv_bringup.learning_cases "$@"
