"""Launch the simulator and the PID controller (for full ROS 2 installs with ros2 launch), with
the discovery settings quad-rl uses (localhost only, the fast-discovery Fast DDS profile; both
kept if set); the launch ends when the controller has flown its episodes. ``markers:=true``
also starts the markers node (RViz: a MarkerArray on /markers, fixed frame ``world``).

    ros2 launch quad_rl fly.launch.py [markers:=true]
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory('quad_rl'), 'config')
    return LaunchDescription([
        DeclareLaunchArgument('markers', default_value='false',
                              description='also start the markers node (RViz)'),
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')),
        SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE', os.environ.get(
            'FASTRTPS_DEFAULT_PROFILES_FILE', os.path.join(config, 'fastdds_localhost.xml'))),
        Node(package='quad_rl', executable='simulator', name='simulator', output='screen',
             parameters=[os.path.join(config, 'simulator.yaml')]),
        Node(package='quad_rl', executable='controller', name='controller', output='screen',
             parameters=[os.path.join(config, 'controller.yaml')],
             on_exit=Shutdown(reason='the controller has flown its episodes')),
        Node(package='quad_rl', executable='markers', name='markers', output='screen',
             parameters=[{'namespaces': ['/']}],
             condition=IfCondition(LaunchConfiguration('markers'))),
    ])
