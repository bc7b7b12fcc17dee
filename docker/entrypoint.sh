#!/bin/bash
# Entrypoint of the regolith image: sources ROS 2 Jazzy and the colcon workspace, puts the project's
# venv first on PATH, then runs the command it was given, whatever it is:
#
#   docker run IMAGE ros2 run regolith_sim simulator --ros-args -p episodes:=1
#   docker run IMAGE ros2 topic list
#   docker run -it IMAGE bash
#
# The image starts it under `tini -g`, so a stop signal (compose sends SIGINT) reaches `ros2 run`
# and the node it started, as it does when the graph launcher stops a node.
# REGOLITH_ROS_SETUP / REGOLITH_WS_SETUP override the two setup files (other layouts, tests).
set -e

ros_setup=${REGOLITH_ROS_SETUP:-/opt/ros/${ROS_DISTRO:-jazzy}/setup.bash}
ws_setup=${REGOLITH_WS_SETUP:-${REGOLITH_WS:-/opt/regolith/ws}/install/setup.bash}
for f in "$ros_setup" "$ws_setup"; do
  if [[ ! -f "$f" ]]; then
    echo "entrypoint: $f not found" >&2
    exit 1
  fi
done

# The setup scripts read unset variables: no `set -u` around them.
# shellcheck disable=SC1090
source "$ros_setup"
# shellcheck disable=SC1090
source "$ws_setup"

# DDS discovery on this container only unless the caller chose (compose sets SUBNET, on an internal
# network): as env.sh and the graph launcher do.
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}

# The venv sees the distro's rclpy (--system-site-packages); its python and pip come first.
if [[ -n "${VIRTUAL_ENV:-}" && -d "$VIRTUAL_ENV/bin" ]]; then
  export PATH="$VIRTUAL_ENV/bin:$PATH"
fi

if [[ $# -eq 0 ]]; then
  set -- bash
fi
exec "$@"
