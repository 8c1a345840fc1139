#!/usr/bin/env bash
# Studies: many runs without DDS on Dask (an embedded local cluster, or
# --scheduler ADDRESS), resumable; writes DIR/runs.csv, events.csv and plots.
# e.g. scripts/sweep.sh --controllers lqr,posflux --scale mass=0.8:1.2:5 --seeds 10 --out study
exec "$(dirname "${BASH_SOURCE[0]}")/with_env.sh" python -m emv_bringup.study "$@"
