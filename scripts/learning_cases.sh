#!/usr/bin/env bash
# Issue 4's learning cases with both ILC settings through the node graph:
# per-cycle tables, learning curves and docs/cases/README.md (about 4 min).
# Arguments go to learning_cases, e.g. scripts/learning_cases.sh --cases case1
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( (RANDOM % 150) + 1 ))}
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m emv_bringup.learning_cases "$@"
