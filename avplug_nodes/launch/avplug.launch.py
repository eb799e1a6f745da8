"""AVPLUG's node graph for ``ros2 launch`` on a real ROS 2 Jazzy install (after colcon build and sourcing).

    ros2 launch avplug_nodes avplug.launch.py [scene:=tabletop|counter] [tier:=1|2|3] [seed:=N]
        [policy:=avplug|gridsearch|random|nbv] [target:=a19_bulb|mug|cracker_box|mustard_bottle]
        [sensing:=ideal|realistic] [arm:=floating|fetch] [params_file:=FILE] [use_sim_time:=false]
        [respawn:=false] [result_path:=FILE] [live:=false] [live_port:=8765] [bag:=false] [bag_dir:=DIR]

The same graph as ``ros_ws/run_graph.sh`` (``make demo``): sim_bridge and the five avplug_nodes nodes, each its own
process, all with one parameters file (the installed share/avplug_nodes/config/avplug.yaml unless ``params_file``)
plus the episode's scene / tier / seed / policy / target and use_sim_time; the grasp planner's ``workcell`` is the
scene, as the launcher passes it. ``sensing`` and ``arm`` are sim_bridge's ``sensing`` and ``arm_mode``; with
``sensing:=realistic`` the grasp planner gets that sensor's settings (``avplug_msgs_py.sensor_spec``: the near
limit; each 0 = off with the ideal sensor), as run_graph.sh --sensing realistic gives them. When
arm_executive has finished its episode the launch shuts down. A node that dies ends the launch too, unless
``respawn:=true`` (then it is started again, as ``run_graph.sh --respawn`` does). ``live:=true`` also starts the
live view (``avplug_live``, parameter ``port``); ``bag:=true`` records the episode with ``avplug-bag record --out
<bag_dir>`` (rosbag2, MCAP).

Environment: FASTRTPS_DEFAULT_PROFILES_FILE is set to avplug_msgs_py's Fast DDS profile (a 128 MB shared-memory
segment for camera-sized messages; see the file) and RMW_IMPLEMENTATION to rmw_fastrtps_cpp, each unless already
set. Unlike run_graph.sh this file neither reserves a ROS_DOMAIN_ID nor restricts discovery to localhost: on a robot
the camera driver may run on another host.

test/foundation/test_foundation_launch.py checks this file statically (no launch wheels on the development machine).
"""
import os
import time

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, ExecuteProcess, LogInfo, RegisterEventHandler,
                            SetEnvironmentVariable, Shutdown)
from launch.conditions import IfCondition, UnlessCondition
from launch.event_handlers import OnProcessExit
from launch.substitutions import EnvironmentVariable, LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import ExecutableInPackage

from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS

RESPAWN_DELAY_S = 1.0  # also lets the shutdown after a finished episode arrive before a respawn would


def _fastdds_profile() -> str:
    """avplug_msgs_py's Fast DDS profile: the installed share/ copy, else the one inside the Python package."""
    try:
        path = os.path.join(get_package_share_directory('avplug_msgs_py'), 'config', 'fastdds_large_data.xml')
        if os.path.isfile(path):
            return path
    except PackageNotFoundError:
        pass
    try:
        from avplug_msgs_py import FASTDDS_PROFILES_FILE
    except ImportError:
        return ''
    return FASTDDS_PROFILES_FILE if os.path.isfile(FASTDDS_PROFILES_FILE) else ''


def _is_true(context, name: str) -> bool:
    return LaunchConfiguration(name).perform(context).strip().lower() in ('true', '1', 'yes', 'on')


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory('avplug_nodes'), 'config', 'avplug.yaml')
    bools = ['true', 'false', 'True', 'False', '1', '0']
    arguments = [
        # same values and defaults as ros_ws/run_graph.sh
        DeclareLaunchArgument('scene', default_value='tabletop', choices=['tabletop', 'counter'],
                              description='scene (the grasp planner\'s workcell too)'),
        DeclareLaunchArgument('tier', default_value='1', choices=['1', '2', '3'], description='clutter tier'),
        DeclareLaunchArgument('seed', default_value='0', description='scene seed (non-negative integer)'),
        DeclareLaunchArgument('policy', default_value='avplug', choices=['avplug', 'gridsearch', 'random', 'nbv'],
                              description="the view_planner's policy"),
        DeclareLaunchArgument('target', default_value='a19_bulb',
                              choices=['a19_bulb', 'mug', 'cracker_box', 'mustard_bottle'],
                              description='the known target (sim_bridge places it, view_planner plans with its model)'),
        DeclareLaunchArgument('sensing', default_value='ideal', choices=['ideal', 'realistic'],
                              description="sim_bridge's sensor model (realistic: the grasp planner's near limit too)"),
        DeclareLaunchArgument('arm', default_value='floating', choices=['floating', 'fetch'],
                              description="sim_bridge's arm_mode (fetch: IK, unreachable views refused)"),
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='the parameters file every node gets'),
        DeclareLaunchArgument('use_sim_time', default_value='false', choices=bools,
                              description='use_sim_time of every node'),
        DeclareLaunchArgument('respawn', default_value='false', choices=bools,
                              description='start a node that died again (else the launch shuts down)'),
        DeclareLaunchArgument('result_path', default_value='',
                              description="arm_executive writes the episode's result JSON here (empty: nowhere)"),
        DeclareLaunchArgument('live', default_value='false', choices=bools,
                              description='also start the live view, avplug_live (Foxglove WebSocket protocol)'),
        DeclareLaunchArgument('live_port', default_value='8765', description="the live view's port"),
        DeclareLaunchArgument('bag', default_value='false', choices=bools,
                              description='record the episode with avplug-bag record (rosbag2, MCAP)'),
        DeclareLaunchArgument('bag_dir', default_value=os.path.join(
            os.getcwd(), time.strftime('avplug_bag_%Y%m%d-%H%M%S')), description='the bag folder (must not exist)'),
    ]

    environment = [
        SetEnvironmentVariable('RMW_IMPLEMENTATION',
                               EnvironmentVariable('RMW_IMPLEMENTATION', default_value='rmw_fastrtps_cpp')),
    ]
    profile = _fastdds_profile()
    if profile:
        environment.append(SetEnvironmentVariable(
            'FASTRTPS_DEFAULT_PROFILES_FILE', EnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE',
                                                                  default_value=profile)))

    scene = LaunchConfiguration('scene')
    params_file = LaunchConfiguration('params_file')
    respawn = LaunchConfiguration('respawn')
    # what run_graph.sh gives every node with -p (a node's own section in the file wins, as there)
    episode = {
        'scene': ParameterValue(scene, value_type=str),
        'tier': ParameterValue(LaunchConfiguration('tier'), value_type=int),
        'seed': ParameterValue(LaunchConfiguration('seed'), value_type=int),
        'policy': ParameterValue(LaunchConfiguration('policy'), value_type=str),
        'target': ParameterValue(LaunchConfiguration('target'), value_type=str),
        'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool),
    }

    sim_bridge = Node(package='sim_bridge', executable='sim_bridge', output='screen',
                      parameters=[params_file, episode,
                                  {'sensing': ParameterValue(LaunchConfiguration('sensing'), value_type=str),
                                   'arm_mode': ParameterValue(LaunchConfiguration('arm'), value_type=str)}],
                      respawn=respawn, respawn_delay=RESPAWN_DELAY_S)
    # the grasp planner's settings for the realistic sensor (its near limit, its depth noise), else 0 (each one off)
    sensor_grasp = {key: ParameterValue(PythonExpression([f"{value!r} if '", LaunchConfiguration('sensing'),
                                                          "' == 'realistic' else 0"]), value_type=type(value))
                    for key, value in NOISY_SENSOR_GRASP_PARAMS.items()}
    octree_mapper = Node(package='avplug_nodes', executable='octree_mapper', output='screen',
                         parameters=[params_file, episode], respawn=respawn, respawn_delay=RESPAWN_DELAY_S)
    target_detector = Node(package='avplug_nodes', executable='target_detector', output='screen',
                           parameters=[params_file, episode], respawn=respawn, respawn_delay=RESPAWN_DELAY_S)
    suction_grasp_planner = Node(  # the robot knows its fixed surroundings: the scene's workcell
        package='avplug_nodes', executable='suction_grasp_planner', output='screen',
        parameters=[params_file, episode, {'workcell': ParameterValue(scene, value_type=str)}, sensor_grasp],
        respawn=respawn, respawn_delay=RESPAWN_DELAY_S)
    view_planner = Node(  # its graspability gain judges the seen surface by the grasp planner's tests: same sensor
        package='avplug_nodes', executable='view_planner', output='screen',
        parameters=[params_file, episode, sensor_grasp], respawn=respawn, respawn_delay=RESPAWN_DELAY_S)
    avplug_live = Node(package='avplug_nodes', executable='avplug_live', output='screen',
                       parameters=[params_file, episode,
                                   {'port': ParameterValue(LaunchConfiguration('live_port'), value_type=int)}],
                       respawn=respawn, respawn_delay=RESPAWN_DELAY_S,
                       condition=IfCondition(LaunchConfiguration('live')))
    bag_record = ExecuteProcess(
        cmd=[ExecutableInPackage(package='avplug_nodes', executable='avplug-bag'), 'record', '--out',
             LaunchConfiguration('bag_dir')],
        output='screen', condition=IfCondition(LaunchConfiguration('bag')))
    arm_executive = Node(
        package='avplug_nodes', executable='arm_executive', output='screen',
        parameters=[params_file, episode,
                    {'result_path': ParameterValue(LaunchConfiguration('result_path'), value_type=str)}],
        respawn=respawn, respawn_delay=RESPAWN_DELAY_S)

    def executive_exited(event, context):
        # an exit of its own (0 success / interrupted, 1 episode failure, 2 could not start) ends the episode; a
        # signal's death (returncode < 0) is a crash, ridden through with respawn:=true as run_graph.sh does
        if context.is_shutdown:  # stopped with the rest of the graph
            return None
        if event.returncode < 0 and _is_true(context, 'respawn'):
            return [LogInfo(msg=f'arm_executive died (exit code {event.returncode}); respawning')]
        return [LogInfo(msg=f'arm_executive finished (exit code {event.returncode}); shutting down'),
                Shutdown(reason='arm_executive finished its episode')]

    def server_exited(event, context):
        if context.is_shutdown:  # stopped with the rest of the graph
            return None
        # without respawn a node's death ends the episode, as in run_graph.sh (respawn:=true restarts it instead)
        return [LogInfo(msg=f'{event.process_name} exited mid-episode (exit code {event.returncode}); shutting down '
                            '(use respawn:=true to restart it)'),
                Shutdown(reason=f'{event.process_name} exited mid-episode')]

    handlers = [RegisterEventHandler(OnProcessExit(target_action=arm_executive, on_exit=executive_exited))]
    for server in (sim_bridge, octree_mapper, target_detector, suction_grasp_planner, view_planner):
        handlers.append(RegisterEventHandler(OnProcessExit(target_action=server, on_exit=server_exited),
                                             condition=UnlessCondition(respawn)))

    return LaunchDescription([
        *arguments, *environment, *handlers,
        sim_bridge, octree_mapper, target_detector, suction_grasp_planner, view_planner, avplug_live, bag_record,
        arm_executive,
    ])
