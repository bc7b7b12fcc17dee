# shellcheck shell=bash
# Source this file (`source env.sh`) to use the project from a shell: it activates the venv made
# by scripts/setup.sh and overlays the colcon workspace, so `ros2 run regolith_sim ...` works.
REGOLITH_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)
REGOLITH_VENV=${REGOLITH_VENV:-$REGOLITH_ROOT/.venv}
if [[ ! -f "$REGOLITH_ROOT/ros2_ws/install/setup.bash" || ! -x "$REGOLITH_VENV/bin/python" ]]; then
  echo "env.sh: not set up yet; run $REGOLITH_ROOT/scripts/setup.sh first" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$REGOLITH_VENV/bin/activate"
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$REGOLITH_VENV:"*) ;;
  *) export AMENT_PREFIX_PATH="$REGOLITH_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
# shellcheck disable=SC1091
source "$REGOLITH_ROOT/ros2_ws/install/setup.bash"
export ROS_DISTRO=${ROS_DISTRO:-jazzy}
export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
# DDS discovery on this machine only, unless you chose: any host of the subnet with the same
# ROS_DOMAIN_ID could otherwise publish efforts to the arm or reset the episode. For nodes on
# several hosts, export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (on every host) before sourcing this.
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
# faster discovery at start-up (see the file); a profile of your own takes precedence
export FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-$REGOLITH_ROOT/ros2_ws/src/regolith_bringup/config/fastdds.xml}
export PYTHONUNBUFFERED=1
