#!/usr/bin/env bash
# Source ROS 2 Jazzy, the AVPLUG venv (pip's numpy, open3d, pybullet, ... over the image's Python 3.12) and the
# colcon-built workspace, then run the command (default: one demo episode, ros_ws/run_graph.sh --mode ros2).
# run_graph.sh and avplug.launch.py set FASTRTPS_DEFAULT_PROFILES_FILE (unless set) and RMW_IMPLEMENTATION
# (rmw_fastrtps_cpp unless set) themselves; for nodes started by hand with `ros2 run`, export the profile here too.
set -e
source /opt/ros/jazzy/setup.bash
source /opt/avplug-venv/bin/activate
source /avplug/ros_ws/install/setup.bash
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-/avplug/ros_ws/install/avplug_msgs_py/share/avplug_msgs_py/config/fastdds_large_data.xml}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
exec "$@"
