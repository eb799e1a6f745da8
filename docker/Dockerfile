# AVPLUG on a real ROS 2 Jazzy install: the same three ament_python packages, colcon-built, run with `ros2 run`.
#   docker build -f docker/Dockerfile -t avplug .        (from the repository root)
#   docker run --rm avplug                                (one demo episode: ros_ws/run_graph.sh with ros2 run)
#   docker run --rm -it avplug bash -c 'ros2 run avplug_nodes view_planner --ros-args -p policy:=gridsearch'
# No Docker engine runs on the development machine; test/foundation checks this file statically.
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive PIP_BREAK_SYSTEM_PACKAGES=1 PYTHONUNBUFFERED=1

# rclpy, common_interfaces and Fast DDS come from the base image; rosbag2's MCAP plugin lets `ros2 bag` read our bags.
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-scipy python3-yaml python3-matplotlib python3-psutil \
        python3-colcon-common-extensions libusb-1.0-0 libgl1 libgomp1 \
        ros-jazzy-rosbag2-storage-mcap \
    && rm -rf /var/lib/apt/lists/*

COPY docker/requirements-docker.txt /tmp/requirements-docker.txt
RUN pip3 install --no-cache-dir -r /tmp/requirements-docker.txt

WORKDIR /avplug
COPY avplug_msgs_py ./avplug_msgs_py
COPY avplug_nodes ./avplug_nodes
COPY sim_bridge ./sim_bridge
COPY ros_ws ./ros_ws

RUN source /opt/ros/jazzy/setup.bash \
    && cd ros_ws && colcon build --symlink-install \
    && source install/setup.bash \
    && for exe in octree_mapper target_detector view_planner suction_grasp_planner arm_executive; do \
         ros2 pkg executables avplug_nodes | grep -qw "$exe" || { echo "missing executable $exe"; exit 1; }; done \
    && ros2 pkg executables sim_bridge | grep -qw sim_bridge

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash", "/avplug/ros_ws/run_graph.sh", "--scene", "tabletop", "--tier", "1", "--seed", "0", "--policy", "avplug"]
