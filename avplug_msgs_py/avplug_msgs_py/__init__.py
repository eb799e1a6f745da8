"""AVPLUG contract package.

The single place that names every topic, service and frame of the AVPLUG graph (:mod:`.names`), gives the QoS
profile of each (:mod:`.qos`), and converts numpy arrays to and from standard ROS 2 messages (the codec modules).

Pure-numpy modules (:mod:`.camera_model`, :mod:`.errors`) import no ROS code at all, so ROS-free cores can use them;
codec modules import message classes, never ``rclpy`` itself (except :mod:`.qos`).
"""
from avplug_msgs_py.errors import MessageDecodeError  # noqa: F401
