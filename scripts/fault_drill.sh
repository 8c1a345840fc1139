#!/usr/bin/env bash
# Fault drill (issue 8): run the graph through every fault scenario and print
# scenario, outcome, data lost, time to recover.  Arguments go to fault_drill,
# e.g. scripts/fault_drill.sh plant_restart --cycles 20 --json out/drill.json
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( (RANDOM % 150) + 1 ))}
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m emv_bringup.fault_drill "$@"
