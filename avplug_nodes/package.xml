<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>avplug_nodes</name>
  <version>0.1.0</version>
  <description>AVPLUG node graph: octree mapper, target detector, view planner, suction grasp planner and arm executive, each a thin rclpy shell over ROS-free cores.</description>
  <maintainer email="avplug@example.com">AVPLUG team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>avplug_msgs_py</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>        <!-- /clock (use_sim_time) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>       <!-- parameter descriptors, the mapper's parameter service -->
  <!-- launch/avplug.launch.py (`ros2 launch avplug_nodes avplug.launch.py`) -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>   <!-- avplug-report figures -->
  <!-- pip-only packages, through rosdep's pip keys (docker/requirements pins the versions) -->
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- numba, octomap-python, mcap and foxglove-sdk (avplug_live, the Foxglove live view: import foxglove) have no
       rosdep key: docker/requirements installs them with pip -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
