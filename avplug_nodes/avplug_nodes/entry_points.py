"""Console scripts of ``avplug_nodes`` (setup.py ``entry_points``; ``ros2 run avplug_nodes <exe>`` on a real install).

This module imports nothing heavy: the SIGINT / SIGTERM handler of ``avplug_nodes.shutdown`` is installed before the
node's module (rclpy, numpy, numba, OpenCV ...) is imported, so a signal that lands while importing or warming up
still ends the process with exit code 0 (``shutdown.run_main``).
"""
from __future__ import annotations

from avplug_nodes import shutdown

shutdown.install()


def octree_mapper() -> None:
    shutdown.run_main('avplug_nodes.octree_mapper_node')


def target_detector() -> None:
    shutdown.run_main('avplug_nodes.target_detector_node')


def view_planner() -> None:
    shutdown.run_main('avplug_nodes.view_planner_node')


def suction_grasp_planner() -> None:
    shutdown.run_main('avplug_nodes.suction_grasp_planner_node')


def arm_executive() -> None:
    shutdown.run_main('avplug_nodes.arm_executive_node')


def avplug_live() -> None:
    shutdown.run_main('avplug_nodes.avplug_live_node')


def avplug_bag() -> int:
    # the recorder always finishes opening its bag, so that a stop at any moment leaves a readable one
    return shutdown.run_main('avplug_nodes.tools.bag', defer=True)


def avplug_report() -> None:
    shutdown.run_main('avplug_nodes.tools.report')


def avplug_cloud_talker() -> None:
    shutdown.run_main('avplug_nodes.tools.cloud_probe', 'talker_main')


def avplug_cloud_listener() -> None:
    shutdown.run_main('avplug_nodes.tools.cloud_probe', 'listener_main')
