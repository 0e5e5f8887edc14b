"""The built-in sim's laser scan: ranges from a robot to the walls of its square arena (no ROS)."""

from __future__ import annotations

import math
from typing import Any

from .config import SCAN_BEAMS
from .kinematics import Pose

__all__ = ["fill_scan", "to_wall"]


def to_wall(x: float, y: float, angle: float, half: float) -> float:
    """The distance from ``(x, y)`` along ``angle`` to the wall of a square arena."""
    distances = []
    for position, direction in ((x, math.cos(angle)), (y, math.sin(angle))):
        if direction > 1e-12:
            distances.append((half - position) / direction)
        elif direction < -1e-12:
            distances.append((-half - position) / direction)
    return max(0.0, min(distances))


def fill_scan(message: Any, stamp: tuple[int, int], frame: str, pose: Pose, half: float) -> Any:
    """``message`` (a ``sensor_msgs/LaserScan``) with ``SCAN_BEAMS`` beams from ``pose``: ahead,
    left, behind, right; the robot's walls are ``half`` from the origin; returns it."""
    step = 2 * math.pi / SCAN_BEAMS
    message.header.stamp.sec, message.header.stamp.nanosec = stamp
    message.header.frame_id = frame
    message.angle_min, message.angle_increment = 0.0, step
    message.angle_max = step * (SCAN_BEAMS - 1)
    message.range_min, message.range_max = 0.0, 2 * half * math.sqrt(2)
    message.ranges = [to_wall(pose.x, pose.y, pose.yaw + k * step, half) for k in range(SCAN_BEAMS)]
    return message
