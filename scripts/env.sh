# Source me: the testbench's environment (venv, ament index, installed workspace).
# Defines `emv_run PKG EXE [ARGS...]`: `ros2 run` where a ros2 CLI exists,
# the installed executable otherwise.
_emv_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ -z "${ROS_DISTRO:-}" ] || ! command -v ros2 >/dev/null 2>&1; then
  # PyPI wheels: no ROS install to source, the venv is the underlay
  # shellcheck disable=SC1091
  source "$_emv_root/.venv/bin/activate"
  export AMENT_PREFIX_PATH="$_emv_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
# shellcheck disable=SC1091
source "$_emv_root/ros2_ws/install/setup.bash"
# the bench's Fast DDS profile (a larger shared-memory port queue, 0.1 s heartbeats:
# docs/running.md), unless the shell names its own
export FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-$_emv_root/ros2_ws/install/emv_bringup/share/emv_bringup/config/fastdds.xml}
emv_run() {
  local pkg=$1 exe=$2; shift 2
  if command -v ros2 >/dev/null 2>&1; then
    ros2 run "$pkg" "$exe" "$@"
  else
    "$_emv_root/ros2_ws/install/$pkg/lib/$pkg/$exe" "$@"
  fi
}
