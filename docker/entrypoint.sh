#!/usr/bin/env bash
# Source ROS 2 Jazzy and the AVPLUG workspace, then run the command (default: one demo episode via `ros2 run`).
set -e
source /opt/ros/jazzy/setup.bash
source /avplug/ros_ws/install/setup.bash
exec "$@"
