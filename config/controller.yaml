# Parameters of the controller node; defaults in quad_rl/control/pid_control.py (PidConfig) and
# quad_rl/ros/nodes/controller.py (EpisodeConfig).
# /**/controller: the controller node in any namespace (rcl matches full node names: a bare
# `controller:` would reach /controller only).
/**/controller:
  ros__parameters:
    target_position_m: [0.0, 0.0, 1.0]
    episodes: 1
    episode_steps: 240
    seed: 0
