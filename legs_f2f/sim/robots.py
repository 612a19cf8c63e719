"""The robot registry, as the simulator sees it (re-exported from :mod:`wbc.robots`)."""

from wbc.robots import ROBOTS, RobotSpec, RobotSpecError, robot_spec

__all__ = ["ROBOTS", "RobotSpec", "RobotSpecError", "robot_spec"]
