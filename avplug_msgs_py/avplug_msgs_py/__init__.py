"""AVPLUG contract package.

The single place that names every topic, service and frame of the AVPLUG graph (:mod:`.names`), gives the QoS
profile of each (:mod:`.qos`), and converts numpy arrays to and from standard ROS 2 messages (the codec modules).

Pure-numpy modules (:mod:`.camera_model`, :mod:`.errors`) import no ROS code at all, so ROS-free cores can use them;
codec modules import message classes, never ``rclpy`` itself (except :mod:`.qos`).

Codecs (every decode validates and raises :class:`MessageDecodeError` naming the field; encoders take ``stamp`` as
``builtin_interfaces/Time`` or int nanoseconds and raise ValueError for bad arrays):

| module           | message                  | numpy side                                                          |
|------------------|--------------------------|---------------------------------------------------------------------|
| point_cloud2     | sensor_msgs/PointCloud2  | ``cloud_to_xyz`` (N,3)/(H,W,3) float32, ``read_fields``, ``xyz_to_cloud``, ``remove_nans`` |
| image            | sensor_msgs/Image        | ``image_to_array``, ``image_to_depth_m`` (32FC1 m / 16UC1 mm -> float32 m), ``image_to_rgb``, ``array_to_image`` |
| camera_info      | sensor_msgs/CameraInfo   | ``camera_info_to_intrinsics`` -> CameraIntrinsics, ``intrinsics_to_camera_info``, ``depth_image_to_points`` |
| pose             | geometry_msgs/Pose(Stamped) | 4x4 float64 T: ``pose_to_matrix``, ``matrix_to_pose``, ``pose_stamped_to_matrix``, ``matrix_to_pose_stamped`` |
| occupancy_grid   | nav_msgs/OccupancyGrid   | ``occupancy_grid_to_array`` -> (int8 [iy,ix], origin_xyz, resolution_m), ``array_to_occupancy_grid`` |
| stamps           | builtin_interfaces/Time  | ``stamp_to_ns`` / ``ns_to_stamp`` (exact int nanoseconds)           |
| status           | std_msgs/String          | one JSON object: ``json_to_string_msg`` / ``string_msg_to_json``    |
| qos              | (profiles)               | ``SENSOR_DATA_QOS``, ``LATCHED_QOS``, ``RELIABLE_QOS``, ``qos_for_topic`` |

Decoded arrays are zero-copy, read-only views of ``msg.data`` wherever the layout allows: ``.copy()`` to modify.
"""
from avplug_msgs_py.errors import MessageDecodeError  # noqa: F401

import os as _os

# Fast DDS transport profile for one-machine graphs with 640x480 camera messages (see the file's comment): the
# launcher and the test suite export FASTRTPS_DEFAULT_PROFILES_FILE=FASTDDS_PROFILES_FILE unless it is already set.
FASTDDS_PROFILES_FILE = _os.path.join(_os.path.dirname(__file__), 'config', 'fastdds_large_data.xml')
