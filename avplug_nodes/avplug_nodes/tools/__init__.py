"""Command-line tools of the robot-side stack (bags)."""
