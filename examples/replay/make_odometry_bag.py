"""Write a TurtleBot-style odometry bag with rosbags, the way ``ros2 bag record`` lays one out.

``/odom`` (``nav_msgs/msg/Odometry``, 30 Hz, header stamps, frame ids, covariances) and ``/tf``
(``tf2_msgs/msg/TFMessage``: ``odom -> base_footprint`` from the diff-drive controller, and now
and then an unrelated ``map -> odom`` transform), with the QoS profiles a recorder stores. The
robot drives an arc at 0.2 m/s and 0.3 rad/s. Replay it with ``odometry.toml``::

    python examples/replay/make_odometry_bag.py /tmp/odom_bag --storage sqlite3
    marlspec replay /tmp/odom_bag --mapping examples/replay/odometry.toml
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

START_NS = 1_700_000_000_000_000_000
RATE_HZ = 30
FOREVER = QosTime(2147483647, 4294967295)


def qos(durability: QosDurability) -> Qos:
    return Qos(
        QosHistory.UNKNOWN,
        0,
        QosReliability.RELIABLE,
        durability,
        FOREVER,
        FOREVER,
        QosLiveliness.AUTOMATIC,
        FOREVER,
        avoid_ros_namespace_conventions=False,
    )


def write_odometry_bag(
    path: str | Path, *, storage: str = "sqlite3", seconds: float = 20.0, version: int = 8
) -> int:
    """Write the bag; return how many /odom messages it holds."""
    store = get_typestore(Stores.ROS2_HUMBLE if version == 8 else Stores.ROS2_JAZZY)
    types = store.types
    header_t, time_t = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    point_t, quat_t = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Quaternion"]
    pose_t, pose_cov_t = (
        types["geometry_msgs/msg/Pose"],
        types["geometry_msgs/msg/PoseWithCovariance"],
    )
    vec_t, twist_t = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Twist"]
    twist_cov_t = types["geometry_msgs/msg/TwistWithCovariance"]
    odom_t = types["nav_msgs/msg/Odometry"]
    transform_t = types["geometry_msgs/msg/Transform"]
    stamped_t = types["geometry_msgs/msg/TransformStamped"]
    tf_t = types["tf2_msgs/msg/TFMessage"]
    covariance = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]).ravel()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    count = round(seconds * RATE_HZ)
    x = y = yaw = 0.0
    v, w = 0.2, 0.3
    dt = 1.0 / RATE_HZ
    with Writer(path, version=version, storage_plugin=plugin) as writer:  # type: ignore[arg-type]
        odom = writer.add_connection(
            "/odom",
            odom_t.__msgtype__,
            typestore=store,
            offered_qos_profiles=[qos(QosDurability.VOLATILE)],
        )
        tf = writer.add_connection(
            "/tf",
            tf_t.__msgtype__,
            typestore=store,
            offered_qos_profiles=[qos(QosDurability.VOLATILE)],
        )
        for i in range(count):
            stamp_ns = START_NS + round(i * dt * 1e9)
            x += v * dt * math.cos(yaw)
            y += v * dt * math.sin(yaw)
            yaw += w * dt
            stamp = time_t(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
            orientation = quat_t(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
            message = odom_t(
                header=header_t(stamp=stamp, frame_id="odom"),
                child_frame_id="base_footprint",
                pose=pose_cov_t(
                    pose=pose_t(position=point_t(x=x, y=y, z=0.0), orientation=orientation),
                    covariance=covariance,
                ),
                twist=twist_cov_t(
                    twist=twist_t(
                        linear=vec_t(x=v, y=0.0, z=0.0), angular=vec_t(x=0.0, y=0.0, z=w)
                    ),
                    covariance=covariance,
                ),
            )
            # the controller publishes /tf a little after /odom; receive times differ by ~1 ms
            writer.write(odom, stamp_ns + 400_000, store.serialize_cdr(message, odom_t.__msgtype__))
            transforms = [
                stamped_t(
                    header=header_t(stamp=stamp, frame_id="odom"),
                    child_frame_id="base_footprint",
                    transform=transform_t(translation=vec_t(x=x, y=y, z=0.0), rotation=orientation),
                )
            ]
            writer.write(
                tf,
                stamp_ns + 1_300_000,
                store.serialize_cdr(tf_t(transforms=transforms), tf_t.__msgtype__),
            )
            if i % 10 == 5:  # a localisation node's map -> odom, on the same topic
                other = stamped_t(
                    header=header_t(stamp=stamp, frame_id="map"),
                    child_frame_id="odom",
                    transform=transform_t(
                        translation=vec_t(x=0.01, y=0.0, z=0.0),
                        rotation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                writer.write(
                    tf,
                    stamp_ns + 2_100_000,
                    store.serialize_cdr(tf_t(transforms=[other]), tf_t.__msgtype__),
                )
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="the bag directory to create")
    parser.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    count = write_odometry_bag(args.path, storage=args.storage, seconds=args.seconds)
    print(f"wrote {args.path}: {count} /odom messages, {args.storage}")


if __name__ == "__main__":
    main()
