"""AVPLUG nodes: thin rclpy shells (``*_node.py``) over ROS-free cores (:mod:`avplug_nodes.core`)."""
