"""Launch the training graph on a full ROS 2 install: simulator and reward node in /quad_0,
and the learner connecting to them (graph: external, in the launch's ROS_DOMAIN_ID), with the
discovery settings quad-rl uses; the launch ends when the learner does.

    ros2 launch quad_rl train.launch.py steps:=100000
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory('quad_rl'), 'config')
    ns = '/quad_0'  # the learner's first env
    return LaunchDescription([
        DeclareLaunchArgument('steps', default_value='100000'),
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')),
        SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE', os.environ.get(
            'FASTRTPS_DEFAULT_PROFILES_FILE', os.path.join(config, 'fastdds_localhost.xml'))),
        Node(package='quad_rl', executable='simulator', namespace=ns, output='screen',
             # odom_subscribers: the learner and the reward node must get each first state.
             parameters=[os.path.join(config, 'simulator.yaml'),
                         {'initial_position_m': [0.0, 0.0, 1.0], 'odom_subscribers': 2}]),
        # Must match the reward section of config/train_hover.yaml, which the learner uses;
        # reward_subscribers: the learner must get each first reward.
        Node(package='quad_rl', executable='reward', namespace=ns, output='screen',
             parameters=[{'mode': 'env', 'k_exponent': 0.5, 'reward_subscribers': 1}]),
        Node(package='quad_rl', executable='learner', output='screen',
             arguments=['--n-envs', '1', '--steps', LaunchConfiguration('steps')],
             on_exit=Shutdown(reason='the learner has finished')),
    ])
