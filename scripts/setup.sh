#!/usr/bin/env bash
# One-command setup: a virtual environment in the checkout with the pinned
# PyPI dependencies, then `colcon build` of ros2_ws.  Idempotent, and quick
# when nothing changed (it compares stamps of requirements.txt and sources).
# Options: -q quiet (only errors).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$root/.venv"
quiet=0; [ "${1:-}" = "-q" ] && quiet=1
say() { [ $quiet -eq 1 ] || echo "setup: $*"; }
python=${PYTHON:-python3}

if [ ! -x "$venv/bin/python" ]; then
  say "creating virtual environment $venv"
  "$python" -m venv "$venv"
fi
req_hash=$(sha1sum "$root/requirements.txt" | cut -d' ' -f1)
if [ "$(cat "$venv/.requirements.sha1" 2>/dev/null)" != "$req_hash" ]; then
  say "installing pinned dependencies (requirements.txt)"
  "$venv/bin/python" -m pip install -q --upgrade pip
  "$venv/bin/python" -m pip install -q -r "$root/requirements.txt"
  echo "$req_hash" > "$venv/.requirements.sha1"
fi

ws="$root/ros2_ws"
src_hash=$(cd "$ws/src" && find . -type f -not -path '*/__pycache__/*' -print0 | sort -z \
  | xargs -0 sha1sum | sha1sum | cut -d' ' -f1)
if [ "$(cat "$ws/install/.sources.sha1" 2>/dev/null)" != "$src_hash" ]; then
  say "building the workspace (colcon build)"
  # the ROS wheels put their ament index into the venv prefix
  export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  (cd "$ws" && PATH="$venv/bin:$PATH" colcon --log-base log build \
     --event-handlers console_cohesion- status- summary- > "$ws/colcon_build.log" 2>&1) || {
    echo "setup: colcon build failed, see $ws/colcon_build.log" >&2; tail -30 "$ws/colcon_build.log" >&2; exit 1; }
  types=$(cd "$ws" && PATH="$venv/bin:$PATH" colcon list | awk '{print $3}' | sort -u)
  if [ "$types" != "(ros.ament_python)" ]; then
    echo "setup: a package is not recognised as ros.ament_python (invalid package.xml?):" >&2
    (cd "$ws" && PATH="$venv/bin:$PATH" colcon list) >&2; exit 1
  fi
  echo "$src_hash" > "$ws/install/.sources.sha1"
fi
say "ready (source scripts/env.sh to use it in a shell)"
