"""Control and reward, ROS-free: the cascaded PID (pid_control), a trained policy behind the
controller interface (pilot), the Multi-PID reward (reward) with its attention (attention),
and where its weights go (focus)."""
