"""``ros2 launch dualstage_ros dualstage.launch.py`` on a full ROS 2 Jazzy install.

Starts the three nodes of the loop as separate processes with the package's configuration
(``share/dualstage_ros/config/dualstage.yaml``): the trajectory generator, the PCSMC controller
and the simulated stage (a lifecycle node, configured and activated by itself through its
``autostart`` parameter), plus the bag recorder unless ``record:=false``.

Arguments: ``mode:=lockstep|realtime`` (stage timing), ``use_sim_time:=true`` (nodes on the
stage's ``/clock``; set false in realtime with hardware), ``namespace:=<ns>`` (moves the whole
axis: every topic of the contract is relative), ``config:=<file>`` (another YAML),
``record:=true|false``, ``live:=true`` (the ``live_view`` node: Foxglove WebSocket on
``live_port:=8765``).

The package's own launcher, ``dualstage run``, does the same from the venv without ``launch``
installed (and drives the stage's lifecycle itself). This file is kept plain: standard
``launch_ros.actions.Node`` actions only.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "dualstage_ros"


def generate_launch_description() -> LaunchDescription:
    default_config = os.path.join(get_package_share_directory(PACKAGE), "config", "dualstage.yaml")
    config = LaunchConfiguration("config")
    mode = LaunchConfiguration("mode")
    use_sim_time = LaunchConfiguration("use_sim_time")
    namespace = LaunchConfiguration("namespace")
    common = [config, {"use_sim_time": use_sim_time}]
    live_port = ParameterValue(LaunchConfiguration("live_port"), value_type=int)
    return LaunchDescription(
        [
            DeclareLaunchArgument("config", default_value=default_config),
            DeclareLaunchArgument("mode", default_value="lockstep"),
            DeclareLaunchArgument("use_sim_time", default_value="true"),
            DeclareLaunchArgument("namespace", default_value=""),
            DeclareLaunchArgument("record", default_value="true"),
            DeclareLaunchArgument("live", default_value="false"),
            DeclareLaunchArgument("live_port", default_value="8765"),
            Node(
                package=PACKAGE,
                executable="trajectory_generator",
                name="trajectory_generator",
                namespace=namespace,
                parameters=common,
                output="screen",
            ),
            Node(
                package=PACKAGE,
                executable="pcsmc_controller",
                name="pcsmc_controller",
                namespace=namespace,
                parameters=common,
                output="screen",
            ),
            Node(
                package=PACKAGE,
                executable="bag_recorder",
                name="bag_recorder",
                namespace=namespace,
                parameters=common,
                output="screen",
                condition=IfCondition(LaunchConfiguration("record")),
            ),
            Node(
                package=PACKAGE,
                executable="live_view",
                name="live_view",
                namespace=namespace,
                parameters=[*common, {"port": live_port}],
                output="screen",
                condition=IfCondition(LaunchConfiguration("live")),
            ),
            Node(
                package=PACKAGE,
                executable="stage_simulator",
                name="stage_simulator",
                namespace=namespace,
                parameters=[*common, {"mode": mode, "autostart": True}],
                output="screen",
            ),
        ]
    )
