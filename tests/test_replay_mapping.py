"""Mapping files parse once into typed records; every mistake is one clear ReplayError line."""

from __future__ import annotations

import dataclasses
import math

import pytest
from replay_bags import COMMIT_MAPPING, ODOMETRY_MAPPING

from marlspec.replay import (
    FieldSource,
    RecordedRunMapping,
    ReplayError,
    RewardFunction,
    StepRule,
    TopicMapping,
    load_mapping,
)

OBSERVATION = "[agents.a]\n[[agents.a.observation]]\ntopic='/o'\nfields=['x']\n"


def write(tmp_path, text, name="mapping.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_the_example_odometry_mapping_loads_into_frozen_records():
    mapping = load_mapping(ODOMETRY_MAPPING)
    assert isinstance(mapping, TopicMapping)
    assert mapping.step.rule is StepRule.DRIVER
    assert mapping.step.topic == "/odom"
    assert mapping.episode_steps == 300
    (robot,) = mapping.agents
    assert robot.name == "robot"
    assert robot.observation[1] == FieldSource(
        "/tf",
        ("transforms[0].transform.translation.x", "transforms[0].transform.translation.y"),
        (("transforms[0].child_frame_id", "base_footprint"),),
    )
    assert robot.reward.function == RewardFunction.OBSERVATION_DELTA_NORM
    assert robot.reward.components == (0, 1)
    assert mapping.topics() == ("/odom", "/tf")
    with pytest.raises(dataclasses.FrozenInstanceError):
        mapping.episode_steps = 1  # type: ignore[misc]


def test_agents_keep_the_order_of_the_file(tmp_path):
    mapping = load_mapping(write(tmp_path, COMMIT_MAPPING))
    assert [a.name for a in mapping.agents] == ["robot_0", "robot_1"]
    assert mapping.agents[0].reward.topic == "/robot_0/reward"
    assert mapping.agents[0].low == -math.inf


def test_a_recording_mapping_needs_only_its_table(tmp_path):
    assert load_mapping(write(tmp_path, "[recorded]\n")) == RecordedRunMapping()
    assert load_mapping(write(tmp_path, '[recorded]\nnamespace = "/run7/"\n')).namespace == "/run7"


def test_yaml_mappings_load_like_toml(tmp_path):
    yaml_text = """
version: 1
step: {rule: period, period: 0.05}
agents:
  robot:
    observation:
      - {topic: /odom, fields: [pose.pose.position.x]}
"""
    mapping = load_mapping(write(tmp_path, yaml_text, "mapping.yaml"))
    assert mapping.step.rule is StepRule.PERIOD
    assert mapping.step.period_ns == 50_000_000


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[step]\nrule = 'driver'\ntopic = '/odom'\n", "needs [agents.NAME] tables"),
        ("version = 2\n[recorded]\n", "version must be 1"),
        ("[recorded]\nnamespaces = '/x'\n", "unknown key(s) 'namespaces'"),
        (
            "[step]\nrule = 'sometimes'\n" + OBSERVATION,
            "rule must be one of commit, driver, period, target",
        ),
        (
            "[step]\nrule = 'target'\ntopic = '/cmd'\n" + OBSERVATION,
            "the target rule needs period = seconds > 0",
        ),
        (
            "[step]\nrule = 'target'\ntopic = '/cmd'\nperiod = 0.05\nstamp = 'header..stamp'\n"
            + OBSERVATION,
            "stamp must be a field path",
        ),
        (
            "[step]\nrule = 'target'\nperiod = 0.05\n" + OBSERVATION,
            "topic must be a topic name",
        ),
        (
            "[step]\nrule = 'period'\n" + OBSERVATION,
            "needs period = seconds > 0",
        ),
        (
            "[step]\nrule = 'driver'\ntopic='/o'\n" + OBSERVATION.replace("['x']", "['x..y']"),
            "must be a field path",
        ),
        (
            "[step]\nrule = 'driver'\ntopic='/o'\n[agents.a]\nreward = {function = 'luck'}\n"
            "[[agents.a.observation]]\ntopic='/o'\nfields=['x']\n",
            "function must be one of zero, observation_delta_norm or module:attr",
        ),
        (
            "[step]\nrule = 'driver'\ntopic='/o'\n[agents.a]\n",
            "needs at least one [[...observation]]",
        ),
        ("[recorded\n", "invalid TOML"),
    ],
)
def test_a_bad_mapping_is_one_clear_line(tmp_path, text, says):
    with pytest.raises(ReplayError) as err:
        load_mapping(write(tmp_path, text))
    message = str(err.value)
    assert says in message
    assert "\n" not in message
    assert "mapping.toml" in message


YAML_AGENT = "agents:\n  robot:\n    observation:\n      - {topic: /odom, fields: [x]}\n"


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (  # safe_load kept the last: the first observation dropped, the replay passed
            "version: 1\nstep: {rule: driver, topic: /odom}\nagents:\n  robot:\n"
            "    observation:\n      - {topic: /odom, fields: [x]}\n"
            "    observation:\n      - {topic: /odom, fields: [y]}\n",
            "the key 'observation' is given twice (at line 7, column 5)",
        ),
        (
            "step: {rule: driver, topic: /odom}\nstep: {rule: driver, topic: /cmd}\n" + YAML_AGENT,
            "the key 'step' is given twice (at line 2, column 1)",
        ),
        (  # agents 1 and True were one agent; None was an agent id
            "step: {rule: driver, topic: /odom}\nagents:\n  1:\n    observation: []\n",
            "keys must be strings, got int 1 (at line 3, column 3)",
        ),
        (
            "step: {rule: driver, topic: /odom}\nagents:\n  ~:\n    observation: []\n",
            "keys must be strings, got NoneType None",
        ),
        (  # nested aliases: 553 bytes grew to gigabytes
            "a: &a [x, x]\nb: &b [*a, *a]\nversion: *b\n",
            "an alias (*name) is not allowed: write the value out (at line 2, column 8)",
        ),
        (
            "base: &base {rule: driver}\nstep:\n  <<: *base\n  topic: /odom\n" + YAML_AGENT,
            "is not allowed",
        ),
    ],
    ids=["key-twice", "table-twice", "int-agent", "null-agent", "aliases", "merge-key"],
)
def test_a_yaml_mapping_is_held_to_what_toml_allows(tmp_path, text, says):
    pytest.importorskip("yaml")
    with pytest.raises(ReplayError) as err:
        load_mapping(write(tmp_path, text, "mapping.yaml"))
    message = str(err.value)
    assert says in message, message
    assert "\n" not in message


def test_a_mapping_that_starts_with_a_bom_loads(tmp_path):
    text = "\ufeff[step]\nrule = 'driver'\ntopic = '/o'\n" + OBSERVATION
    mapping = load_mapping(write(tmp_path, text))
    assert [agent.name for agent in mapping.agents] == ["a"]


def test_a_missing_mapping_file_is_a_replay_error(tmp_path):
    with pytest.raises(ReplayError, match="does not exist"):
        load_mapping(tmp_path / "nope.toml")
