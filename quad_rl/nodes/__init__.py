"""Thin ROS 2 nodes around the ROS-free core: parameters, message conversion, lockstep."""
