<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sim_bridge</name>
  <version>0.1.0</version>
  <description>pybullet stand-in for a Fetch with a wrist RGB-D camera and suction cup: the seed's tabletop and counter scenes, camera topics, arm IK, grasp execution, and the avplug-bench harness.</description>
  <maintainer email="avplug@example.com">AVPLUG team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>avplug_msgs_py</exec_depend>
  <exec_depend>avplug_nodes</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>        <!-- /clock (use_sim_time) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>        <!-- sensing, scene placement, report statistics -->
  <exec_depend>python3-yaml</exec_depend>         <!-- scene files -->
  <exec_depend>python3-matplotlib</exec_depend>   <!-- avplug-bench plots -->
  <!-- pip-only packages, through rosdep's pip keys (docker/requirements pins the versions) -->
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-open3d-pip</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
