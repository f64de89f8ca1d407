"""The simulation, ROS-free: the PyBullet vehicle (physics), the gymnasium hover env on it
(hover_env) and the in-process flight of a controller (flight)."""
