#!/usr/bin/env bash
# Plant-loop benchmark: set up the environment, then benchmarks/plant_loop.py.
# Arguments go to it, e.g. benchmarks/run_plant.sh --json out/plant_loop.json
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup.sh" -q
# env.sh is not written for nounset
set +u
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
cd "$root"
exec python benchmarks/plant_loop.py "$@"
