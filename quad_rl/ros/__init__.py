"""The ROS side: everything that imports rclpy, message packages or ament_index. It imports the
core; the core never imports it."""
