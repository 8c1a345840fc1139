#!/usr/bin/env bash
# Fault drill: run the graph through every fault scenario and print scenario,
# runs passed, outcome, data lost, time to recover.  Arguments go to
# fault_drill, e.g. scripts/fault_drill.sh plant_restart --cycles 20 --json out/drill.json,
# or as a CI gate would: scripts/fault_drill.sh --repeat 5 --load 2
# (every scenario gets a ROS_DOMAIN_ID of its own, emv_common.domains).
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m emv_bringup.fault_drill "$@"
