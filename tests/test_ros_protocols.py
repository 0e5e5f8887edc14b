"""Reset protocols and wake-ups of the commit board, service requests, configuration of commit
sources and reset protocols, and the connector's error texts (no ROS graph needed)."""

from __future__ import annotations

import threading
import time

import pytest

from marlspec.errors import ContractViolation
from marlspec.ros import CommitTimeout, ConnectorConfig, ServiceCall, load_config
from marlspec.ros.board import CommitBoard
from marlspec.ros.task import Sample

pytestmark = pytest.mark.timeout(30)

AGENTS = ("robot_0", "robot_1")


def sample(commit: int, x: float = 0.0) -> Sample:
    return Sample(commit, x, 0.0, 0.0, 0.0, 0.0)


# -- reset protocols -------------------------------------------------------------------------


def test_a_late_pre_reset_message_is_never_the_reset_observation_when_the_clock_restarts():
    # the observed failure: after the reset's reply, commit 72 (sent before the reset) arrived
    # and was taken; then the restarted clock's commit 1 read as ROS-2 "went backwards"
    board = CommitBoard(AGENTS)
    for agent in AGENTS:
        board.offer(agent, sample(71))
    board.epoch_restart()
    board.offer("robot_0", sample(72))  # in flight from before the reset
    board.offer("robot_0", sample(71))  # a second message of the same commit, also before
    board.offer("robot_0", sample(1, x=5.0))
    board.offer("robot_1", sample(0, x=6.0))
    board.offer("robot_1", sample(1))
    got = board.wait(AGENTS, 0.5)
    assert got is not None
    assert {a: (s.commit, s.x) for a, s in got.items()} == {
        "robot_0": (1, 5.0),
        "robot_1": (0, 6.0),
    }
    assert board.stats.before_reset == 2
    assert board.arm_next() == 2
    board.offer("robot_0", sample(2))
    board.offer("robot_1", sample(2))
    assert board.wait(AGENTS, 0.5) is not None  # no ROS-2 from the dropped messages


def test_after_a_restart_a_commit_that_goes_back_again_is_still_ros_2():
    board = CommitBoard(AGENTS)
    for agent in AGENTS:
        board.offer(agent, sample(10))
    board.epoch_restart()
    board.offer("robot_0", sample(3))
    board.offer("robot_0", sample(2))
    with pytest.raises(ContractViolation) as caught:
        board.wait(AGENTS, 0.5)
    assert caught.value.clause == "ROS-2"


def test_a_restart_needs_a_baseline_of_every_robot_and_says_why_it_still_waits():
    board = CommitBoard(AGENTS)
    board.offer("robot_0", sample(5))
    with pytest.raises(RuntimeError, match="robot_1"):
        board.epoch_restart()
    board.offer("robot_1", sample(5))
    board.epoch_restart()
    assert board.restart_note() == ""
    board.offer("robot_0", sample(6))  # a clock that did not go back
    assert board.wait(AGENTS, 0.05) is None
    assert "reset_protocol" in board.restart_note()


def test_a_fresh_reset_takes_only_messages_past_the_newest_seen_at_the_answer():
    board = CommitBoard(AGENTS)
    board.epoch(0)
    for agent in AGENTS:
        board.offer(agent, sample(4))
    assert board.epoch_fresh(2) == 6
    for agent in AGENTS:
        board.offer(agent, sample(5))
    assert board.wait(AGENTS, 0.05) is None
    for agent in AGENTS:
        board.offer(agent, sample(6))
    got = board.wait(AGENTS, 0.5)
    assert got is not None
    assert {s.commit for s in got.values()} == {6}


def test_wait_for_a_newer_commit_wakes_on_arrival_not_at_its_timeout():
    board = CommitBoard(AGENTS)
    board.epoch(0)
    for agent in AGENTS:
        board.offer(agent, sample(1))
    board.arm_next()
    for agent in AGENTS:
        board.offer(agent, sample(2))  # the step's responses are in: nothing more is awaited
    feeder = threading.Timer(0.05, board.offer, ("robot_0", sample(3)))
    start = time.monotonic()
    feeder.start()
    assert board.wait_newest(3, 10.0)
    assert time.monotonic() - start < 2.0
    feeder.join()


def test_a_first_message_of_every_robot_is_waited_for_bounded():
    board = CommitBoard(AGENTS)
    board.offer("robot_0", sample(0))
    assert board.wait_seen(AGENTS, 0.05) == ["robot_1"]
    threading.Timer(0.05, board.offer, ("robot_1", sample(0))).start()
    start = time.monotonic()
    assert board.wait_seen(AGENTS, 10.0) == []
    assert time.monotonic() - start < 2.0


# -- configuration ---------------------------------------------------------------------------


def test_request_fields_and_service_calls_load_from_toml(tmp_path):
    path = tmp_path / "graph.toml"
    path.write_text(
        'reset_service = "/world/default/control"\n'
        'reset_type = "std_srvs/srv/Empty"\n'
        'reset_protocol = "stamps_back"\n'
        'commit_source = "clock"\n'
        "[reset_request]\n"
        "reset.all = true\n"
        "[pause]\n"
        'service = "/sim/pause"\n'
        'type = "std_srvs/srv/SetBool"\n'
        "request = { data = true }\n",
        encoding="utf-8",
    )
    config = load_config(path)
    assert config.reset_request == (("reset.all", True),)
    assert config.pause == ServiceCall("/sim/pause", "std_srvs/srv/SetBool", (("data", True),))
    assert config.unpause == ServiceCall()
    assert config.reset_protocol == "stamps_back"
    assert config.commit_source == "clock"


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"commit_source": "field"}, "commit_field"),
        ({"commit_source": "sundial"}, "commit_source"),
        ({"reset_protocol": "stamps_back", "reset_type": ""}, "reset service"),
        ({"reset_protocol": "stamps_back", "await_observations": False}, "await_observations"),
        ({"reset_protocol": "stamps_back", "commit_source": "arrival"}, "arrival"),
        ({"reset_settle": -1}, "reset_settle"),
        ({"reset_request": {"data": [1, 2]}}, "reset_request.data"),
    ],
)
def test_inconsistent_protocol_settings_are_refused_naming_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        ConnectorConfig(**changes)


def test_a_service_call_needs_both_a_name_and_a_type():
    with pytest.raises(ValueError, match="both a service and a type"):
        ServiceCall("/sim/pause")


def test_a_timeout_with_no_robot_to_blame_says_what_did_not_answer():
    error = CommitTimeout("reset", 5.0, None, {}, "the reset service /x did not answer")
    assert str(error) == "env.reset() gave up after 5 s: the reset service /x did not answer"
    assert "from ;" not in str(error)


# -- service requests (message classes only) -------------------------------------------------


def test_a_request_is_built_field_by_field_and_a_wrong_field_or_kind_is_named():
    pytest.importorskip("rclpy")
    from lifecycle_msgs.srv import ChangeState
    from std_srvs.srv import SetBool

    from marlspec.ros.sources import build_request

    request = build_request(ChangeState, (("transition.id", 3), ("transition.label", "go")), "r")
    assert (request.transition.id, request.transition.label) == (3, "go")
    assert build_request(SetBool, (("data", True),), "r").data is True
    with pytest.raises(ValueError, match=r"no field 'reset'.*its fields: transition"):
        build_request(ChangeState, (("reset.all", True),), "reset_request")
    with pytest.raises(ValueError, match=r"transition\.id is a uint8, got 'x'"):
        build_request(ChangeState, (("transition.id", "x"),), "reset_request")
    with pytest.raises(ValueError, match="is a boolean"):
        build_request(SetBool, (("data", 1),), "pause.request")


def test_qos_policies_are_named_not_numbered():
    qos = pytest.importorskip("rclpy.qos")
    from marlspec.ros.graph import _policy

    assert _policy(qos.DurabilityPolicy.TRANSIENT_LOCAL) == "transient_local"
    assert _policy(qos.ReliabilityPolicy.BEST_EFFORT) == "best_effort"
