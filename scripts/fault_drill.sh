#!/usr/bin/env bash
# Fault drill (issue 8): run the graph through every fault scenario and print
# scenario, outcome, data lost, time to recover.  Arguments go to fault_drill,
# e.g. scripts/fault_drill.sh plant_restart --cycles 20 --json out/drill.json
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup.sh" -q
set +u   # colcon's setup.bash reads unset variables
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
cd "$root"
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( (RANDOM % 150) + 1 ))}
exec python -m emv_bringup.fault_drill "$@"
