"""Hostile payloads, definitions, mapping numbers and log times (a red team's F4, F6, F7, F8):
each is a BAG finding (exit 1) or a one-line usage error (exit 2), never an internal error (exit
3) or work that grows with what a message claims instead of what it holds; the honest input next
to each replays without a finding."""

from __future__ import annotations

import struct
import tracemalloc
from pathlib import Path
from typing import Any

import pytest
from replay_bags import JAZZY, clauses, mapping_file, write_bag

from marlspec.cli import main
from marlspec.replay import replay_bag
from marlspec.replay.errors import ReplayError
from marlspec.replay.mapping import load_mapping
from marlspec.replay.varcdr import layout_groups

CDR = b"\x00\x01\x00\x00"  # little-endian CDR encapsulation header
RIHS01 = "RIHS01_" + "0" * 64
T0 = 1_000_000_000
DT = 100_000_000
SEPARATOR = "=" * 80 + "\n"


def driver_mapping(tmp: Path, topic: str, field: str) -> Path:
    return mapping_file(
        tmp,
        f'[step]\nrule = "driver"\ntopic = "{topic}"\n[agents.a]\n[[agents.a.observation]]\n'
        f'topic = "{topic}"\nfields = ["{field}"]\n',
    )


def own_type_bag(
    path: Path, msgtype: str, msgdef: str, payloads: list[bytes], *, t0: int = T0
) -> Path:
    """``/x`` messages of a type only ``msgdef`` (the bag's own definition) defines."""
    return write_bag(
        path,
        [("/x", msgtype, t0 + i * DT, data) for i, data in enumerate(payloads)],
        msgdefs={"/x": (msgdef, RIHS01)},
    )


# -- F4: a sequence claiming more elements than the message holds -------------------------------

POLYGON = "geometry_msgs/msg/Polygon"


def polygon(points: list[tuple[float, float, float]], claimed: int | None = None) -> bytes:
    """A Polygon's CDR bytes; ``claimed``: the point count its length prefix says instead."""
    count = len(points) if claimed is None else claimed
    return CDR + struct.pack("<I", count) + b"".join(struct.pack("<fff", *p) for p in points)


def polygon_bag(path: Path, first: bytes) -> Path:
    messages = [first] + [polygon([(float(i), 0.0, 0.0), (0.0, 1.0, 0.0)]) for i in range(1, 10)]
    return write_bag(path, [("/poly", POLYGON, T0 + i * DT, m) for i, m in enumerate(messages)])


def walk_peak(payloads: list[bytes], msgtype: str = POLYGON) -> tuple[Any, int]:
    """``layout_groups``' answer for ``payloads`` and the most memory it held meanwhile."""
    tracemalloc.start()
    try:
        groups = layout_groups(
            payloads, msgtype, JAZZY.fielddefs, JAZZY.deserialize_cdr, JAZZY.max_sequence_length
        )
        return groups, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_polygon_claiming_more_points_than_its_bytes_is_refused_without_placing_them(
    tmp_path,
):
    claims = 2**14  # 28 bytes that claim 16384 points (12 bytes each)
    hostile = polygon([(1.0, 0.0, 0.0)], claimed=claims)
    honest = polygon([(1.0, 0.0, 0.0)])
    groups, peak = walk_peak([hostile, honest])
    assert groups is None  # rosbags decodes the topic, and refuses the message
    assert peak < 1 << 20, f"{peak} bytes to lay out a 28-byte message"  # not per claimed point
    bag = polygon_bag(tmp_path / "claims", hostile)
    m = driver_mapping(tmp_path, "/poly", "points[0].x")
    assert clauses(replay_bag(bag, m)) == ["BAG-1"]
    assert main(["replay", str(bag), "--mapping", str(m)]) == 1


def test_an_honest_polygon_keeps_the_vectorized_layout_and_replays(tmp_path):
    big = polygon([(float(i), 0.0, 0.0) for i in range(1000)])
    groups, _ = walk_peak([big, big])
    assert groups is not None
    assert len(groups) == 1
    bag = polygon_bag(tmp_path / "honest", polygon([(0.0, 0.0, 0.0), (1.0, 1.0, 0.0)]))
    assert clauses(replay_bag(bag, driver_mapping(tmp_path, "/poly", "points[0].x"))) == []


SAMPLES = "rt/msg/Samples"


def test_a_sequence_of_numbers_claiming_billions_of_elements_is_bag_1(tmp_path):
    msgdef = "float64 data\nfloat64[] values\n"
    honest = CDR + struct.pack("<dI4x", 1.0, 2) + struct.pack("<dd", 2.0, 3.0)
    claims = CDR + struct.pack("<dI", 1.0, 3_000_000_000)  # beyond a numpy dimension too
    m = driver_mapping(tmp_path, "/x", "data")
    good = own_type_bag(tmp_path / "good", SAMPLES, msgdef, [honest] * 5)
    assert clauses(replay_bag(good, m)) == []
    bad = own_type_bag(tmp_path / "bad", SAMPLES, msgdef, [claims] + [honest] * 4)
    assert clauses(replay_bag(bad, m)) == ["BAG-1"]


def test_a_definition_with_a_fixed_array_of_billions_is_not_a_fixed_layout(tmp_path, capsys):
    wide = "float64 data\nfloat64[3000000000] values\n"  # 24 GB a message: none fits
    bag = own_type_bag(tmp_path / "wide", "rt/msg/Wide", wide, [CDR + struct.pack("<d", 1.0)] * 5)
    assert main(["bag", "info", str(bag)]) == 0
    assert "fixed" not in capsys.readouterr().out.split("/x", 1)[1].split("\n", 1)[0]
    assert clauses(replay_bag(bag, driver_mapping(tmp_path, "/x", "data"))) == ["BAG-1"]
    narrow = own_type_bag(
        tmp_path / "narrow",
        "rt/msg/Narrow",
        "float64 data\nfloat64[2] values\n",
        [CDR + struct.pack("<ddd", 1.0, 2.0, 3.0)] * 5,
    )
    assert clauses(replay_bag(narrow, driver_mapping(tmp_path, "/x", "data"))) == []


# -- F6: recursive definitions, and nesting past a bound ----------------------------------------


def test_a_type_that_contains_itself_is_bag_3_everywhere(tmp_path, capsys):
    bag = own_type_bag(
        tmp_path / "self",
        "rt/msg/A",
        "float64 x\nrt/msg/A child\n",
        [CDR + struct.pack("<d", 1.0)] * 5,
    )
    m = driver_mapping(tmp_path, "/x", "x")
    result = replay_bag(bag, m)
    assert clauses(result) == ["BAG-3"]
    assert "rt/msg/A" in result.findings[0].message
    assert main(["replay", str(bag), "--mapping", str(m)]) == 1
    assert main(["bag", "info", str(bag)]) == 0
    assert "BAG-3" in capsys.readouterr().out
    assert main(["bag", "mapping", str(bag)]) in (0, 2)  # nothing to map: never exit 3


def nested_nodes(depth: int) -> bytes:
    """A ``rt/msg/Node`` (``float64 v``, ``rt/msg/Node[] children``) nested ``depth`` deep."""
    body = bytearray()
    for level in range(depth + 1):
        body += b"\0" * (-len(body) % 8) + struct.pack("<d", float(level))
        body += struct.pack("<I", 1 if level < depth else 0)
    return CDR + bytes(body)


def test_a_type_that_contains_itself_through_a_sequence_is_bag_3(tmp_path, capsys):
    bag = own_type_bag(
        tmp_path / "tree",
        "rt/msg/Node",
        "float64 v\nrt/msg/Node[] children\n",
        [nested_nodes(3000)] + [nested_nodes(2)] * 4,
    )
    m = driver_mapping(tmp_path, "/x", "v")
    assert clauses(replay_bag(bag, m)) == ["BAG-3"]
    assert main(["bag", "info", str(bag), "--json", "-"]) == 0
    assert "BAG-3" in capsys.readouterr().out


def chain(levels: int) -> tuple[str, bytes]:
    """A definition of ``levels`` distinct types, each holding a sequence of the next (one
    element), and a message filling every level."""
    names = [f"rt/msg/Level{i}" for i in range(levels)]
    parts = []
    for i, name in enumerate(names):
        below = f"{names[i + 1]}[] below\n" if i + 1 < levels else ""
        text = f"float64 x\n{below}"
        parts.append(text if i == 0 else f"{SEPARATOR}MSG: {name}\n{text}")
    body = bytearray()
    for i in range(levels):
        body += b"\0" * (-len(body) % 8) + struct.pack("<d", float(i))
        if i + 1 < levels:
            body += struct.pack("<I", 1)
    return "".join(parts), CDR + bytes(body)


def test_a_chain_of_1000_distinct_nested_types_is_bag_3(tmp_path, capsys):
    msgdef, data = chain(1000)
    far = own_type_bag(tmp_path / "far", "rt/msg/Level0", msgdef, [data] * 2)
    assert clauses(replay_bag(far, driver_mapping(tmp_path, "/x", "x"))) == ["BAG-3"]
    assert main(["bag", "info", str(far)]) == 0
    assert "BAG-3" in capsys.readouterr().out


def test_nesting_deeper_than_the_bound_is_bag_3_and_up_to_it_replays(tmp_path):
    from marlspec.replay.typedefs import MAX_NESTING

    m = driver_mapping(tmp_path, "/x", "x")
    msgdef, data = chain(MAX_NESTING)
    deepest = own_type_bag(tmp_path / "deepest", "rt/msg/Level0", msgdef, [data] * 5)
    assert clauses(replay_bag(deepest, m)) == []
    msgdef, data = chain(MAX_NESTING + 1)
    deeper = own_type_bag(tmp_path / "deeper", "rt/msg/Level0", msgdef, [data] * 5)
    assert clauses(replay_bag(deeper, m)) == ["BAG-3"]


# -- F7: numbers in a mapping that are not finite where they must be ----------------------------

X_OBSERVATION = '[[agents.a.observation]]\ntopic = "/x"\nfields = ["data"]\n'
PERIOD = '[step]\nrule = "period"\nperiod = {}\n[agents.a]\n' + X_OBSERVATION
TARGET = '[step]\nrule = "target"\ntopic = "/x"\nstamp = "data"\nperiod = {}\n[agents.a]\n'
BOUNDS = '[step]\nrule = "driver"\ntopic = "/x"\n[agents.a]\n{}\n' + X_OBSERVATION

BAD_NUMBERS = {
    "period-nan": (PERIOD.format("nan"), "period"),
    "period-inf": (PERIOD.format("inf"), "period"),
    "period-minus-inf": (PERIOD.format("-inf"), "period"),
    "period-past-int64-ns": (PERIOD.format("1e300"), "period"),
    "target-period-nan": (TARGET.format("nan") + X_OBSERVATION, "period"),
    "low-nan": (BOUNDS.format("low = nan"), "low"),
    "high-nan": (BOUNDS.format("high = nan"), "high"),
    "low-inf": (BOUNDS.format("low = inf"), "low"),
    "high-minus-inf": (BOUNDS.format("high = -inf"), "high"),
    "low-above-high": (BOUNDS.format("low = 2.0\nhigh = 1.0"), "low"),
}


def float_bag(path: Path, t0: int = T0, n: int = 30) -> Path:
    return write_bag(
        path,
        [("/x", "std_msgs/msg/Float64", t0 + i * DT, CDR + struct.pack("<d", i)) for i in range(n)],
    )


@pytest.mark.parametrize(("text", "key"), BAD_NUMBERS.values(), ids=BAD_NUMBERS.keys())
def test_a_number_a_mapping_cannot_use_is_one_usage_line_naming_its_key(
    tmp_path, capsys, text, key
):
    path = mapping_file(tmp_path, text)
    with pytest.raises(ReplayError, match=key):
        load_mapping(path)
    bag = float_bag(tmp_path / "floats")
    assert main(["replay", str(bag), "--mapping", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert key in err[0]


def test_finite_numbers_and_the_open_bounds_still_replay(tmp_path):
    bag = float_bag(tmp_path / "floats")
    for text in (
        PERIOD.format("0.1"),
        PERIOD.format("1"),
        BOUNDS.format("low = -inf\nhigh = inf"),
        BOUNDS.format("low = -1.0\nhigh = 100"),
        BOUNDS.format("low = 0.0\nhigh = 29.0"),
    ):
        assert clauses(replay_bag(bag, load_mapping(mapping_file(tmp_path, text)))) == [], text


# -- F8: log times beyond rosbag2's int64 nanoseconds -------------------------------------------

INT64_MAX = 2**63 - 1


def test_log_times_beyond_int64_are_bag_1_and_bag_info_still_lists_them(tmp_path, capsys):
    bag = float_bag(tmp_path / "u64", t0=2**64 - 10**10)
    m = driver_mapping(tmp_path, "/x", "data")
    assert clauses(replay_bag(bag, m)) == ["BAG-1"]
    assert main(["replay", str(bag), "--mapping", str(m)]) == 1
    assert "BAG-1" in capsys.readouterr().err
    period = mapping_file(tmp_path, PERIOD.format("0.1"), "period.toml")
    assert clauses(replay_bag(bag, period)) == ["BAG-1"]
    assert main(["bag", "info", str(bag)]) == 0


def test_the_last_log_time_int64_holds_replays(tmp_path):
    bag = float_bag(tmp_path / "edge", t0=INT64_MAX - 29 * DT, n=30)  # the last at INT64_MAX
    assert clauses(replay_bag(bag, driver_mapping(tmp_path, "/x", "data"))) == []
    period = mapping_file(tmp_path, PERIOD.format("0.1"), "period.toml")
    assert clauses(replay_bag(bag, period)) == []


def test_a_chunk_is_decompressed_to_its_header_size_and_never_past_it():
    # rosbags decompresses a chunk whole: a 32 kB zstd chunk took 2 GB (and passed); one that
    # says more than the machine has is refused before anything is decompressed
    import lz4.frame
    from backports import zstd

    from marlspec.replay.mcapchunk import CorruptMcap, decompress

    for name, compress in (("zstd", zstd.compress), ("lz4", lz4.frame.compress)):
        data = compress(b"\0" * 100_000)
        with pytest.raises(CorruptMcap, match="decompression bomb"):
            decompress(data, name, 1 << 60)
        with pytest.raises(CorruptMcap, match="more than the 1000 bytes its header says"):
            decompress(data, name, 1000)  # the header lies low: stopped at 1001 bytes
        with pytest.raises(CorruptMcap, match="100000 bytes, not the 100001"):
            decompress(data, name, 100_001)
        assert decompress(data, name, 100_000) == b"\0" * 100_000
        assert decompress(data + data, name, 200_000) == b"\0" * 200_000  # two frames
