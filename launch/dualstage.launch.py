"""``ros2 launch dualstage_ros dualstage.launch.py`` on a full ROS 2 Jazzy install.

Starts the three nodes of the loop with the package's configuration: the trajectory generator,
the PCSMC controller and the simulated stage (a lifecycle node, configured and activated by
itself through its ``autostart`` parameter), plus the bag recorder unless ``record:=false``.

Arguments:

- ``mode:=lockstep|realtime`` (loop timing of every node);
- ``config:=<file>``: default ``config/dualstage.yaml`` in lockstep and
  ``config/realtime_1khz.yaml`` in realtime (gains stable with the realtime delay);
- ``layout:=auto|separate|stage+controller|all``: which nodes share a process; ``auto``
  (default) = ``separate`` in lockstep, ``stage+controller`` in realtime (the controller beside
  the stage in one ``dualstage_composed --nodes stage+controller`` process, the trajectory
  generator apart: the layout that holds 1 kHz, docs/nodes.md);
- ``use_sim_time:=auto|true|false``: ``auto`` = true in lockstep (nodes on the stage's
  ``/clock``), false in realtime;
- ``namespace:=<ns>`` (moves the whole axis: every topic of the contract is relative);
- ``record:=true|false``; ``live:=true`` (the ``live_view`` node: Foxglove WebSocket on
  ``live_port:=8765``, docs/live.md);
- ``start_when_subscribed:='joint_states,reference,command'``: hold the first move until
  subscribers other than the loop's nodes (e.g. a ``ros2 bag record``) are matched on those
  topics; ``wait_for_start:=true``: hold it until ``ros2 service call
  /trajectory_generator/start std_srvs/srv/Trigger`` (docs/bags.md).

The stage waits for the trajectory's ``move_start`` event (``wait_for_move_start``): lockstep
step 0 is held until the start gate opens. The package's own launcher, ``dualstage run``, does
the same from the venv without ``launch`` installed. This file is kept plain: standard
``launch_ros.actions.Node`` actions with conditions only.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "dualstage_ros"


def generate_launch_description() -> LaunchDescription:
    share = os.path.join(get_package_share_directory(PACKAGE), "config")
    lockstep_config = os.path.join(share, "dualstage.yaml")
    realtime_config = os.path.join(share, "realtime_1khz.yaml")
    mode = LaunchConfiguration("mode")
    namespace = LaunchConfiguration("namespace")
    config_arg = LaunchConfiguration("config")
    layout_arg = LaunchConfiguration("layout")
    sim_arg = LaunchConfiguration("use_sim_time")
    q = "'"
    config = PythonExpression(
        [
            q, config_arg, q, " if ", q, config_arg, q, " else (",
            repr(realtime_config), " if ", q, mode, q, " == 'realtime' else ",
            repr(lockstep_config), ")",
        ]
    )  # fmt: skip
    layout = PythonExpression(
        [
            "(('stage+controller' if ", q, mode, q, " == 'realtime' else 'separate') if ",
            q, layout_arg, q, " == 'auto' else ", q, layout_arg, q, ")",
        ]
    )  # fmt: skip
    use_sim_time = PythonExpression(
        [
            "(", q, mode, q, " == 'lockstep') if ", q, sim_arg, q, " == 'auto' else (",
            q, sim_arg, q, ".lower() == 'true')",
        ]
    )  # fmt: skip
    separate = PythonExpression([q, layout, q, " == 'separate'"])
    composed = PythonExpression([q, layout, q, " != 'separate'"])
    traj_apart = PythonExpression([q, layout, q, " != 'all'"])
    # with the recorder, every node waits for its readers before its first message (as
    # ``dualstage run`` does), so the bag holds the run from its first sample in either mode
    sim = {
        "use_sim_time": ParameterValue(use_sim_time, value_type=bool),
        "wait_for_recorder": ParameterValue(LaunchConfiguration("record"), value_type=bool),
    }
    traj_params = {
        "mode": mode,
        "start_when_subscribed": ParameterValue(
            LaunchConfiguration("start_when_subscribed"), value_type=str
        ),
        "wait_for_start": ParameterValue(LaunchConfiguration("wait_for_start"), value_type=bool),
    }
    stage_params = {"mode": mode, "autostart": True, "wait_for_move_start": True}
    # one process of several nodes: node-specific overrides (the controller's own ``mode`` is
    # its structure, dual|coarse_only; its loop timing is ``loop_mode``)
    composed_ros_args = [
        "-p", ["stage_simulator:mode:=", mode],
        "-p", "stage_simulator:autostart:=true",
        "-p", "stage_simulator:wait_for_move_start:=true",
        "-p", ["pcsmc_controller:loop_mode:=", mode],
        "-p", ["trajectory_generator:mode:=", mode],
        "-p", ["trajectory_generator:wait_for_start:=", LaunchConfiguration("wait_for_start")],
    ]  # fmt: skip
    live_port = ParameterValue(LaunchConfiguration("live_port"), value_type=int)
    return LaunchDescription(
        [
            DeclareLaunchArgument("config", default_value=""),
            DeclareLaunchArgument("mode", default_value="lockstep"),
            DeclareLaunchArgument("layout", default_value="auto"),
            DeclareLaunchArgument("use_sim_time", default_value="auto"),
            DeclareLaunchArgument("namespace", default_value=""),
            DeclareLaunchArgument("record", default_value="true"),
            DeclareLaunchArgument("start_when_subscribed", default_value=""),
            DeclareLaunchArgument("wait_for_start", default_value="false"),
            DeclareLaunchArgument("live", default_value="false"),
            DeclareLaunchArgument("live_port", default_value="8765"),
            Node(
                package=PACKAGE,
                executable="trajectory_generator",
                name="trajectory_generator",
                namespace=namespace,
                parameters=[config, sim, traj_params],
                output="screen",
                condition=IfCondition(traj_apart),
            ),
            Node(
                package=PACKAGE,
                executable="pcsmc_controller",
                name="pcsmc_controller",
                namespace=namespace,
                parameters=[config, sim, {"loop_mode": mode}],
                output="screen",
                condition=IfCondition(separate),
            ),
            Node(
                package=PACKAGE,
                executable="stage_simulator",
                name="stage_simulator",
                namespace=namespace,
                parameters=[config, sim, stage_params],
                output="screen",
                condition=IfCondition(separate),
            ),
            Node(  # no name: it would rename every node of the process
                package=PACKAGE,
                executable="dualstage_composed",
                namespace=namespace,
                arguments=["--nodes", layout],
                parameters=[config, sim],
                ros_arguments=composed_ros_args,
                output="screen",
                condition=IfCondition(composed),
            ),
            Node(
                package=PACKAGE,
                executable="bag_recorder",
                name="bag_recorder",
                namespace=namespace,
                parameters=[config, sim],
                output="screen",
                condition=IfCondition(LaunchConfiguration("record")),
            ),
            Node(
                package=PACKAGE,
                executable="live_view",
                name="live_view",
                namespace=namespace,
                parameters=[config, sim, {"port": live_port}],
                output="screen",
                condition=IfCondition(LaunchConfiguration("live")),
            ),
        ]
    )
