"""quad_rl: sim-in-the-loop RL of quadrotor control over ROS 2 topics. Importing it registers
the hover task with gymnasium by an entry-point string (nothing more is imported until
``gymnasium.make`` builds it): ``gymnasium.make('quad_rl/Hover-v0')`` in process, or over
the graph with ``graph='composed' | 'processes' | 'external'`` (see
quad_rl.registration.make_env)."""

import gymnasium

gymnasium.register(id='quad_rl/Hover-v0', entry_point='quad_rl.registration:make_env')
