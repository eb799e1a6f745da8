# AVPLUG on a real ROS 2 Jazzy install: the three ament_python packages colcon-built on the official image, run with
# `ros2 run` / `ros2 launch`. From the repository root:
#   docker build -f docker/Dockerfile -t avplug .
#   docker run --rm --shm-size=1g -v "$PWD/demo_out:/avplug/demo_out" avplug
#       (one demo episode: ros_ws/run_graph.sh --mode ros2; the last stdout line is the result JSON)
#   docker run --rm --shm-size=1g avplug ros2 launch avplug_nodes avplug.launch.py scene:=counter policy:=gridsearch
#   docker run --rm -it --shm-size=1g avplug bash       (then: ros2 run avplug_nodes view_planner --ros-args ...)
# --shm-size: the Fast DDS profile (avplug_msgs_py/config/fastdds_large_data.xml) gives every participant a 128 MB
# shared-memory segment, and each publisher of camera-sized messages can touch all of its own; Docker's default
# /dev/shm of 64 MB is too small for one (SIGBUS or lost frames), 1 GB holds the whole graph's.
# No Docker engine runs on the development machine; test/foundation/test_foundation_layout.py checks this file
# statically (executables, rosdep keys, the venv, the run line).
#
# Python: Ubuntu 24.04's Python 3.12. rclpy and the message packages come from /opt/ros/jazzy (apt); everything
# pip-only goes into one venv made with --system-site-packages, so those ROS packages stay importable while pip's
# numpy 2.x (opencv-python-headless 5 needs numpy >= 2) shadows apt's numpy 1.26, which the ROS packages pull in and
# which nothing else here is allowed to install over (python3-numpy/scipy/opencv/matplotlib are skipped in rosdep
# below and come pinned from docker/requirements-docker.txt). The generated message extensions read numpy arrays
# through the array struct only (no numpy C-API import), so they work under numpy 2 too.

# --- pybullet 3.2.7 (the version requirements.txt pins) has no cp312 wheel on PyPI (up to cp311 only), and no other
# --- pybullet release has one; the forks that publish cp312 wheels (pybullet-arm64, ...) are not the upstream package.
# --- So the upstream sdist is built once in this stage (build-essential comes with ros-base). numpy is present at build
# --- time, as for PyPI's wheels: pybullet's setup.py enables its numpy support only when it can import numpy. Checked on
# --- the development machine with CPython 3.12.1, numpy 2.4.6, setuptools 79.0.1: builds (23 min on 2 busy cores),
# --- isNumpyEnabled() true, a falling sphere and getCameraImage as with the cp311 wheel.
FROM ros:jazzy-ros-base AS pybullet-wheel
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update && apt-get install -y --no-install-recommends python3-dev python3-venv \
    && rm -rf /var/lib/apt/lists/*
RUN python3 -m venv /opt/build-venv \
    && /opt/build-venv/bin/pip install --no-cache-dir numpy==2.4.6 setuptools==79.0.1 wheel \
    && /opt/build-venv/bin/pip wheel --no-cache-dir --no-deps --no-build-isolation --no-binary pybullet \
         -w /wheels pybullet==3.2.7 \
    && /opt/build-venv/bin/pip install --no-cache-dir --no-deps /wheels/pybullet-3.2.7-*.whl \
    && /opt/build-venv/bin/python -c 'import pybullet; assert pybullet.isNumpyEnabled(), "pybullet built without numpy"'

# --- the image -----------------------------------------------------------------------------------------------------
FROM ros:jazzy-ros-base
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive PYTHONUNBUFFERED=1

# python3-venv for the venv; the system libraries open3d's libOpen3D.so links (libGL, libEGL, libX11, libusb; readelf
# -d of the wheel); rosbag2's MCAP plugin (`ros2 bag info` reads our bags); domain_coordinator, with which
# run_graph.sh reserves a ROS_DOMAIN_ID when none is set
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv libusb-1.0-0 libgl1 libegl1 libx11-6 libgomp1 procps \
        ros-jazzy-rosbag2-storage-mcap ros-jazzy-domain-coordinator \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /avplug
COPY avplug_msgs_py ./avplug_msgs_py
COPY avplug_nodes ./avplug_nodes
COPY sim_bridge ./sim_bridge
COPY ros_ws ./ros_ws

# the apt keys of the three package.xml files; the keys pip serves (pinned, into the venv) are skipped: rosdep would
# apt-install numpy 1.26-era python3-scipy / python3-opencv / python3-matplotlib, and its *-pip keys run an unpinned
# `pip install -U` outside the venv
RUN apt-get update && rosdep update --rosdistro jazzy \
    && rosdep install --from-paths ros_ws/src --ignore-src -y --rosdistro jazzy \
         --skip-keys "python3-numpy python3-scipy python3-opencv python3-matplotlib python3-trimesh-pip python3-rosbags-pip python3-pybullet-pip python3-open3d-pip" \
    && rm -rf /var/lib/apt/lists/*

COPY --from=pybullet-wheel /wheels /tmp/wheels
COPY docker/requirements-docker.txt /tmp/requirements-docker.txt
RUN python3 -m venv --system-site-packages /opt/avplug-venv \
    && /opt/avplug-venv/bin/pip install --no-cache-dir --only-binary=:all: --find-links /tmp/wheels \
         -r /tmp/requirements-docker.txt \
    && rm -rf /tmp/wheels
ENV VIRTUAL_ENV=/opt/avplug-venv PATH=/opt/avplug-venv/bin:$PATH

# colcon's ament_python builds run setup.py with colcon's own interpreter, so the venv's python runs colcon: the
# installed executables then start with #!/opt/avplug-venv/bin/python (pip's numpy, open3d, ...) and still see rclpy
RUN source /opt/ros/jazzy/setup.bash && source /opt/avplug-venv/bin/activate \
    && cd ros_ws && python3 "$(command -v colcon)" build \
    && source install/setup.bash \
    && for exe in octree_mapper target_detector view_planner suction_grasp_planner arm_executive avplug_live avplug-bag avplug-report; do \
         ros2 pkg executables avplug_nodes | grep -qw -- "$exe" || { echo "missing executable $exe"; exit 1; }; done \
    && ros2 pkg executables sim_bridge | grep -qw sim_bridge \
    && head -1 install/avplug_nodes/lib/avplug_nodes/octree_mapper | grep -qx '#!/opt/avplug-venv/bin/python3\?' \
    && test -f "$(ros2 pkg prefix avplug_nodes)/share/avplug_nodes/config/avplug.yaml" \
    && test -f "$(ros2 pkg prefix avplug_msgs_py)/share/avplug_msgs_py/config/fastdds_large_data.xml" \
    && ros2 launch avplug_nodes avplug.launch.py --show-args >/dev/null \
    && python3 -c 'import numpy, cv2, open3d, numba, pybullet, trimesh, rosbags, mcap, rclpy, sensor_msgs.msg; \
                   import avplug_nodes, sim_bridge; assert numpy.__version__.startswith("2."), numpy.__version__'

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash", "/avplug/ros_ws/run_graph.sh", "--mode", "ros2", "--scene", "tabletop", "--tier", "1", "--seed", "0", "--policy", "avplug"]
