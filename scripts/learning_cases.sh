#!/usr/bin/env bash
# The soft-landing cases with both ILC settings through the node graph:
# per-cycle tables, learning curves and docs/cases/README.md.
# Arguments go to learning_cases, e.g. scripts/learning_cases.sh --cases case1
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m emv_bringup.learning_cases "$@"
