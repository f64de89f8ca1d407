# Parameters of the simulator node (ros2 run quad_rl simulator --ros-args --params-file ...).
# Every parameter and its default is in quad_rl/sim/physics.py (SimConfig); list here only what a
# run changes. The values below are the defaults, shown for reference.
# /**/simulator: the simulator node in any namespace (rcl matches full node names: a bare
# `simulator:` would reach /simulator only).
/**/simulator:
  ros__parameters:
    pyb_freq_hz: 240
    ctrl_freq_hz: 30
    drag: true
    ground_effect: true
    motor_time_constant_s: 0.0
    initial_position_m: [0.0, 0.0, 0.1]
    wait_for_disturbance: false
