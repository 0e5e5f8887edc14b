"""Messages with strings and sequences decode by layout group exactly as rosbags decodes them.

The property: on drawn bags of ``tf2_msgs/TFMessage`` (frame ids of several lengths, 0-3
transforms, non-finite numbers) and ``nav_msgs/Odometry``, every source series that the
vectorized tables give equals the one made from rosbags' deserialized objects (the
definition), key for key and bit for bit; and a message rosbags refuses is never taken from a
table (it stays BAG-1).
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from replay_bags import JAZZY, T, write_bag

from marlspec.errors import ContractViolation
from marlspec.replay import RosbagReplayEnv
from marlspec.replay.bagopen import open_bag
from marlspec.replay.mapping import parse_mapping
from marlspec.replay.sources import Decoded, _fast_series, check_sources, object_series

_counter = itertools.count()
FRAMES = ["odom", "map", "base_footprint", "", "läser", "a" * 9]
_number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64), st.integers(-5, 5).map(float)
)


def _header(frame: str, k: int) -> Any:
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=k, nanosec=7), frame_id=frame
    )


def _transform(frame: str, child: str, x: float, k: int) -> Any:
    vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(frame, k),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=vec(x=x, y=-x, z=0.5), rotation=quat(x=0.0, y=0.0, z=0.0, w=1.0)
        ),
    )


def _odometry(frame: str, child: str, x: float, k: int) -> Any:
    point, quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    vec = T["geometry_msgs/msg/Vector3"]
    cov = np.full(36, x)
    cov[35] = k
    return T["nav_msgs/msg/Odometry"](
        header=_header(frame, k),
        child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=point(x=x, y=1.0, z=2.0), orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0)
            ),
            covariance=cov,
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=vec(x=x, y=0, z=0), angular=vec(x=0, y=0, z=x)
            ),
            covariance=cov,
        ),
    )


_tf = st.lists(
    st.tuples(st.sampled_from(FRAMES), st.sampled_from(FRAMES), _number), min_size=0, max_size=3
)
_odom = st.tuples(st.sampled_from(FRAMES), st.sampled_from(FRAMES), _number)

SOURCES: list[dict[str, Any]] = [
    {"topic": "/tf", "fields": ["transforms[0].transform.translation.x"]},
    {
        "topic": "/tf",
        "fields": ["transforms[0].transform.translation.x", "transforms[0].header.stamp.sec"],
        "where": {"transforms[0].child_frame_id": "base_footprint"},
    },
    {
        "topic": "/tf",
        "fields": ["transforms[1].transform.translation.y"],
        "where": {"transforms[0].header.frame_id": ""},
    },
    {
        "topic": "/tf",
        "fields": ["transforms[2].transform.rotation.w"],
        "where": {"transforms[1].transform.translation.z": 0.5},
    },
    {
        "topic": "/odom",
        "fields": ["pose.pose.position.x", "pose.covariance[35]", "twist.twist.angular.z"],
    },
    {"topic": "/odom", "fields": ["pose.pose.position.y"], "where": {"child_frame_id": "läser"}},
    {"topic": "/odom", "fields": ["header.stamp.nanosec"], "where": {"header.frame_id": "odom"}},
]
MAPPING = parse_mapping(
    {"step": {"rule": "driver", "topic": "/odom"}, "agents": {"r": {"observation": SOURCES}}},
    "layouts",
)


def _same(a: Any, b: Any) -> bool:
    return a.keys.tobytes() == b.keys.tobytes() and a.rows.tobytes() == b.rows.tobytes()


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(_tf, min_size=1, max_size=12), st.lists(_odom, min_size=1, max_size=8))
def test_layout_tables_give_the_series_rosbags_objects_give(tmp_path: Path, tfs, odoms) -> None:
    messages = []
    for k, transforms in enumerate(tfs):
        frames = [_transform(f, c, x, k) for f, c, x in transforms]
        messages.append(
            (
                "/tf",
                "tf2_msgs/msg/TFMessage",
                (k + 1) * 1000,
                T["tf2_msgs/msg/TFMessage"](transforms=frames),
            )
        )
    for k, (frame, child, x) in enumerate(odoms):
        messages.append(
            ("/odom", "nav_msgs/msg/Odometry", (k + 1) * 1500, _odometry(frame, child, x, k))
        )
    bag = write_bag(tmp_path / f"bag{next(_counter)}", messages)
    with open_bag(bag) as opened:
        resolved, findings = check_sources(opened, MAPPING)
        assert not findings
        read = opened.read(MAPPING.topics())
        fast, slow = Decoded(opened, read), Decoded(opened, read)
        for source in MAPPING.agents[0].observation:
            for by_time in (False, True):
                got = _fast_series(fast, source, source.fields, by_time)
                want = object_series(slow, source, source.fields, resolved, by_time)
                if got is None:  # nothing matched, or rosbags must decode: same either way
                    assert len(want.keys) == 0 or source.where, source  # tables decode these
                    continue
                assert _same(got, want), (source, got, want)


def test_a_topic_of_one_odometry_layout_is_decoded_from_tables(tmp_path: Path) -> None:
    messages = [
        ("/odom", "nav_msgs/msg/Odometry", (k + 1) * 1000, _odometry("odom", "base", float(k), k))
        for k in range(5)
    ]
    bag = write_bag(tmp_path / "bag", messages)
    with open_bag(bag) as opened:
        decoded = Decoded(opened, opened.read(["/odom"]))
        fixed, groups = decoded.groups("/odom")
    assert not fixed
    assert groups is not None
    assert [len(g.table) for g in groups] == [5]


def _raw(message: Any, msgtype: str) -> bytes:
    return bytes(JAZZY.serialize_cdr(message, msgtype))


@pytest.mark.parametrize("damage", ["no terminator", "bad utf-8"])
def test_a_string_rosbags_refuses_is_bag_1_not_a_table_row(tmp_path: Path, damage: str) -> None:
    good = [_raw(_odometry("odom", "base", float(k), k), "nav_msgs/msg/Odometry") for k in range(4)]
    bad = bytearray(good[2])
    at = bad.index(b"odom\x00")
    if damage == "no terminator":
        bad[at + 4] = ord("x")
    else:
        bad[at] = 0xFF
    data = [*good[:2], bytes(bad), good[3]]
    bag = write_bag(
        tmp_path / "bag",
        [("/odom", "nav_msgs/msg/Odometry", (k + 1) * 1000, d) for k, d in enumerate(data)],
    )
    mapping = parse_mapping(
        {
            "step": {"rule": "driver", "topic": "/odom"},
            "agents": {
                "r": {"observation": [{"topic": "/odom", "fields": ["pose.pose.position.x"]}]}
            },
        },
        "m",
    )
    with pytest.raises(ContractViolation) as caught:
        RosbagReplayEnv(bag, mapping)
    assert [f.clause for f in caught.value.findings] == ["BAG-1"]
