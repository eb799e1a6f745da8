"""The simulator's clock: simulated time for ``/clock`` when the graph runs with ``use_sim_time`` (ROS-free).

Simulated time starts at ``world.FIRST_STAMP_NS`` (1 s: a ROS time of 0 means "not set" to rclpy) and advances

* while the world stands still, at ``real_time_factor`` simulated seconds per wall second (the node ticks it at
  ``clock_rate_hz``), so timers of nodes on simulated time keep running between steps;
* by the simulated duration of each step: a camera move lasts its straight-line distance over ``tool_speed_m_s``
  (a kinematic stand-in for the arm's trajectory: the sim moves the camera instantly), a grasp its approach and lift
  path over the same speed.

So frame stamps and bag times follow the robot's timeline (a long move takes longer) rather than the machine's
render speed. Units: nanoseconds (int) and seconds.
"""
from __future__ import annotations

import numpy as np


class SimClock:
    """Monotonic simulated time in integer nanoseconds."""

    def __init__(self, start_ns: int, tool_speed_m_s: float = 0.25, real_time_factor: float = 1.0):
        if tool_speed_m_s <= 0 or real_time_factor < 0:
            raise ValueError('tool_speed_m_s must be > 0 and real_time_factor >= 0')
        self.now_ns = int(start_ns)
        self.tool_speed_m_s = float(tool_speed_m_s)
        self.real_time_factor = float(real_time_factor)

    def advance_s(self, dt_s: float) -> int:
        """Advance by ``dt_s`` simulated seconds (>= 0); returns the new time."""
        self.now_ns += max(0, int(round(float(dt_s) * 1e9)))
        return self.now_ns

    def tick_wall(self, wall_dt_s: float) -> int:
        """Idle time: ``wall_dt_s`` wall seconds at ``real_time_factor``."""
        return self.advance_s(wall_dt_s * self.real_time_factor)

    def path_duration_s(self, waypoints_m) -> float:
        """Simulated duration of a tool path through ``waypoints_m`` (N x 3, metres) at ``tool_speed_m_s``."""
        w = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
        if len(w) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum()) / self.tool_speed_m_s
