"""Lazy access to rclpy and the message packages, with one clear error when they are missing.

Nothing here imports rclpy at module import: ``import marlspec.ros`` works without ROS 2, and the
first call that needs it raises :class:`~marlspec.ros.errors.RosUnavailable` ("install
marlspec[ros]").
"""

from __future__ import annotations

import importlib
from typing import Any

from .errors import RosUnavailable

__all__ = ["events_executor", "load_interface", "qos_profile", "rclpy_module", "ros_module"]


def rclpy_module() -> Any:
    """``rclpy``, imported on first use (``Any``: rclpy's own annotations are partial)."""
    try:
        return importlib.import_module("rclpy")
    except ImportError as err:  # rclpy present but no RMW also lands here
        raise RosUnavailable(f"rclpy ({err})") from err


def ros_module(name: str) -> Any:
    """A module of the ROS installation, such as ``rclpy.qos`` (``Any``, see above)."""
    rclpy_module()
    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise RosUnavailable(f"{name} ({err})") from err


def events_executor(context: Any) -> Any:
    """rclpy's C++ ``EventsExecutor`` for ``context``, else a ``SingleThreadedExecutor``.

    Spun with ``spin_once(timeout)`` in a loop, the events executor idles at a few per cent of a
    core and moves a message in a fraction of the single-threaded executor's time.
    """
    try:
        factory = ros_module("rclpy.experimental.events_executor").EventsExecutor
    except (RosUnavailable, AttributeError):  # pragma: no cover - part of Jazzy's rclpy
        return ros_module("rclpy.executors").SingleThreadedExecutor(context=context)
    return factory(context=context)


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
    qos = ros_module("rclpy.qos")
    return qos.QoSProfile(
        history=qos.HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability={
            "reliable": qos.ReliabilityPolicy.RELIABLE,
            "best_effort": qos.ReliabilityPolicy.BEST_EFFORT,
        }[reliability],
        durability={
            "volatile": qos.DurabilityPolicy.VOLATILE,
            "transient_local": qos.DurabilityPolicy.TRANSIENT_LOCAL,
        }[durability],
    )
