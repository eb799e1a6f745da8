"""Shared pieces of the DDS measurement scripts (``measure_discovery.py``, ``measure_stock_delivery.py``): each
process's environment, and the spin loop of a process that serves until the measurement is over.

Imported by those scripts from their own folder (``python scripts/NAME.py`` puts it on ``sys.path``).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

# Variables that change Fast DDS's transports; a measurement sets them itself, never inherits them from the shell.
_FASTDDS_SETTINGS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS')


def dds_probe_env(domain_id: int, project_profile: bool, discovery_range: str = 'LOCALHOST') -> dict[str, str]:
    """This process's environment for one DDS participant of a measurement, isolated on ``domain_id`` and, with the
    default ``discovery_range``, on localhost (``SUBNET``: ROS 2's default range, as a real install has it).

    ``project_profile``: the project's Fast DDS profile (``avplug_msgs_py.FASTDDS_PROFILES_FILE``, as the launcher runs
    every node), else stock Fast DDS settings (as rviz2 or a user's node would have).
    """
    from avplug_msgs_py import FASTDDS_PROFILES_FILE

    env = {k: v for k, v in os.environ.items() if k not in _FASTDDS_SETTINGS}
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE=discovery_range,
               RMW_IMPLEMENTATION='rmw_fastrtps_cpp', PYTHONUNBUFFERED='1')
    if project_profile:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = FASTDDS_PROFILES_FILE
    return env


def spin_until_stopped(node, stop_file: Path, timeout_s: float) -> None:
    """Spin ``node`` (an rclpy node) until ``stop_file`` exists or ``timeout_s`` passed (a bound, should the script
    that would create the file die)."""
    import rclpy

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop_file.exists():
        rclpy.spin_once(node, timeout_sec=0.1)
