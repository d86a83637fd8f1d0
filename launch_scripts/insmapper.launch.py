"""Launch insmapper_node with the shipped parameters (colcon / distribution ROS 2 Jazzy users).

    ros2 launch insmapper_ros insmapper.launch.py use_sim_time:=true
    ros2 launch insmapper_ros insmapper.launch.py params_file:=/path/my_params.yaml \
        checkpoint:=/path/model.safetensors

``launch`` and ``launch_ros`` are not on PyPI, so the virtual environment runs
``insmapper_node --ros-args --params-file ...`` directly instead.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """The node, its parameters file, and overrides for sim time and the checkpoint."""
    default_params = PathJoinSubstitution(
        [FindPackageShare('insmapper_ros'), 'config', 'insmapper_node.yaml'])
    use_sim_time = LaunchConfiguration('use_sim_time')
    params_file = LaunchConfiguration('params_file')
    checkpoint = LaunchConfiguration('checkpoint')
    return LaunchDescription([
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='Follow /clock (true when replaying a bag).'),
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='Parameters YAML (/**: ros__parameters:).'),
        DeclareLaunchArgument('checkpoint', default_value='',
                              description="Model checkpoint; '' = bundled or fresh weights."),
        Node(
            package='insmapper_ros',
            executable='insmapper_node',
            name='insmapper_node',
            output='screen',
            emulate_tty=True,
            parameters=[
                params_file,
                {'use_sim_time': ParameterValue(use_sim_time, value_type=bool),
                 'model.checkpoint': ParameterValue(checkpoint, value_type=str)},
            ],
        ),
    ])
