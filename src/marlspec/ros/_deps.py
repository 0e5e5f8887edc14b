"""Lazy access to rclpy and the message packages, with one clear error when they are missing.

Nothing here imports rclpy at module import: ``import marlspec.ros`` works without ROS 2, and the
first call that needs it raises :class:`~marlspec.ros.errors.RosUnavailable` ("install
marlspec[ros]").
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

from .errors import RosUnavailable

__all__ = ["load_interface", "qos_profile", "rclpy_module"]


def rclpy_module() -> ModuleType:
    """``rclpy``, imported on first use."""
    try:
        return importlib.import_module("rclpy")
    except ImportError as err:  # rclpy present but no RMW also lands here
        raise RosUnavailable(f"rclpy ({err})") from err


def load_interface(name: str) -> Any:
    """The message or service class named like ``"nav_msgs/msg/Odometry"``.

    Raises:
        ValueError: for a name that is not ``package/msg|srv/Type``.
        RosUnavailable: when the package cannot be imported or has no such type.
    """
    parts = name.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv") or not all(parts):
        raise ValueError(
            f"interface names look like 'nav_msgs/msg/Odometry' or 'std_srvs/srv/Trigger', "
            f"got {name!r}"
        )
    package, kind, type_name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ImportError as err:
        raise RosUnavailable(f"the interface package {package} ({err})") from err
    try:
        return getattr(module, type_name)
    except AttributeError:
        raise RosUnavailable(f"{name} (package {package} has no {kind} {type_name})") from None


def qos_profile(reliability: str, durability: str, depth: int) -> Any:
    """An rclpy ``QoSProfile`` from the names used in the configuration."""
    rclpy_module()
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability={
            "reliable": ReliabilityPolicy.RELIABLE,
            "best_effort": ReliabilityPolicy.BEST_EFFORT,
        }[reliability],
        durability={
            "volatile": DurabilityPolicy.VOLATILE,
            "transient_local": DurabilityPolicy.TRANSIENT_LOCAL,
        }[durability],
    )
