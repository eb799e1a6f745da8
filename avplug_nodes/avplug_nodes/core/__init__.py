"""ROS-free algorithm cores: numpy in, numpy out. Nothing here imports rclpy or a message class."""
