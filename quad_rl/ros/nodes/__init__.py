"""The ROS 2 nodes, thin around the core: parameters in, messages through quad_rl.ros.protocol."""
