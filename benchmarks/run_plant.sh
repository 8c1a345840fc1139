#!/usr/bin/env bash
# Plant-loop benchmark (benchmarks/plant_loop.py).  Arguments go to it,
# e.g. benchmarks/run_plant.sh --json out/plant_loop.json
exec "$(dirname "${BASH_SOURCE[0]}")/../scripts/with_env.sh" python benchmarks/plant_loop.py "$@"
