"""The canonical encoding keeps values exactly, is canonical, and rejects bad bytes."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from rosbags.typesys import Stores, get_typestore

from marlspec.contracts.frozen import ReadOnlyDict, freeze
from marlspec.replay.codec import CodecError, Opaque, decode, encode
from marlspec.replay.msgs import EVENT_TYPE, RECORD_TYPE, event_cdr, marlspec_types, record_cdr
from marlspec.replay.spaces import space_from_value, space_to_value

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=False),
    st.text(max_size=8),
    st.binary(max_size=8),
)
arrays = hnp.arrays(
    st.sampled_from([np.float32, np.float64, np.int64, np.uint8, np.bool_]),
    hnp.array_shapes(min_dims=0, max_dims=3, max_side=3),
)
values = st.recursive(
    st.one_of(scalars, arrays),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3),
        st.lists(inner, max_size=3).map(tuple),
        st.dictionaries(st.text(max_size=4), inner, max_size=3),
    ),
    max_leaves=10,
)


def same(a, b) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@settings(max_examples=60)
@given(values)
def test_a_decoded_value_equals_the_original_with_its_types(value):
    assert same(decode(encode(value)), value)


@settings(max_examples=60)
@given(values)
def test_a_decoded_value_encodes_to_the_same_bytes(value):
    data = encode(value)
    assert encode(decode(data)) == data


def test_mapping_order_does_not_change_the_encoding():
    assert encode({"a": 1, "b": 2}) == encode({"b": 2, "a": 1})
    assert encode(ReadOnlyDict({"b": 2, "a": 1})) == encode({"a": 1, "b": 2})


def test_types_that_compare_equal_still_encode_apart():
    assert (
        len({encode(1), encode(1.0), encode(True), encode(np.float32(1)), encode(np.int64(1))}) == 5
    )
    assert encode([1, 2]) != encode((1, 2))
    assert encode(np.zeros(2, np.float32)) != encode(np.zeros(2, np.float64))
    assert encode(-0.0) != encode(0.0)


def test_frozen_values_encode_like_their_originals():
    value = {"pos": np.arange(3.0), "flags": [True, False]}
    frozen = freeze(value)
    assert encode(frozen) == encode({"pos": np.arange(3.0), "flags": (True, False)})


def test_numpy_scalars_keep_their_dtype():
    for scalar in (np.float32(1.5), np.int32(-3), np.bool_(True), np.uint16(7)):
        back = decode(encode(scalar))
        assert type(back) is type(scalar)
        assert back == scalar


def test_nan_payloads_and_big_ints_survive():
    assert np.isnan(decode(encode(float("nan"))))
    assert decode(encode(2**100)) == 2**100
    array = np.array([np.nan, -np.inf], dtype=np.float32)
    assert decode(encode(array)).tobytes() == array.tobytes()


def test_other_objects_are_kept_as_their_repr():
    class Thing:
        def __repr__(self) -> str:
            return "Thing()"

    assert decode(encode({"x": Thing()})) == {"x": Opaque("Thing()")}
    assert isinstance(decode(encode(np.array([object()], dtype=object))), Opaque)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"Z",
        b"i\x00",
        encode("abc")[:-1],
        encode(1) + b"\x00",
        b"d\x00\x00\x00\x01l\x00\x00\x00\x00N",
    ],
)
def test_bad_bytes_are_a_codec_error(data):
    with pytest.raises(CodecError):
        decode(data)


@pytest.mark.parametrize(
    "space",
    [
        spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32),
        spaces.Box(np.array([0, -2]), np.array([5, 2]), dtype=np.int64),
        spaces.Discrete(5, start=-1),
        spaces.MultiDiscrete([3, 4]),
        spaces.MultiBinary(4),
        spaces.MultiBinary([2, 2]),
        spaces.Dict({"b": spaces.Discrete(2), "a": spaces.Box(0, 1, (2,))}),
        spaces.Tuple([spaces.Discrete(3), spaces.Box(0, 1, (1,))]),
    ],
)
def test_spaces_round_trip_through_the_codec(space):
    back = space_from_value(decode(encode(space_to_value(space))))
    assert back == space


def test_an_unsupported_space_is_recorded_and_refused_with_a_clear_error():
    from marlspec.replay import ReplayError

    value = decode(encode(space_to_value(spaces.Text(5))))
    with pytest.raises(ReplayError, match="cannot rebuild"):
        space_from_value(value, "observation space of 'a'")


def test_hand_written_cdr_is_what_rosbags_reads():
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(marlspec_types())
    record = store.deserialize_cdr(record_cdr("step", 3, None, b"\x01\x02\x03"), RECORD_TYPE)
    assert (record.kind, record.episode, record.step) == ("step", 3, -1)
    assert bytes(record.payload) == b"\x01\x02\x03"
    for kind in ("", "run", "reset", "checkpoint"):
        data = record_cdr(kind, None, 7, encode({"k": kind}))
        back = store.deserialize_cdr(data, RECORD_TYPE)
        assert decode(bytes(back.payload)) == {"k": kind}
        assert bytes(store.serialize_cdr(back, RECORD_TYPE)) == data
    line = '{"event":"on_flush","episode":0,"step":null}'
    assert store.deserialize_cdr(event_cdr(line), EVENT_TYPE).line == line


def test_str_subclass_keys_are_not_taken_for_str_keys():
    plain = encode({"a": 1, "b": 2})
    assert encode({np.str_("a"): 1, np.str_("b"): 2}) != plain
    assert encode({"b": 2, "a": 1}) == plain
