"""Commit codec, action_age, the commit board, the task and the sim kinematics (no ROS needed)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from marlspec.errors import ContractViolation
from marlspec.ros import (
    ActionAge,
    CommitCodec,
    ConnectorConfig,
    SimConfig,
    SimFaults,
    Stability,
    TaskConfig,
    load_config,
    stability_of,
)
from marlspec.ros.board import CommitBoard
from marlspec.ros.kinematics import MAX_ANGULAR, MAX_LINEAR, Arena
from marlspec.ros.task import GoalTask, Sample

pytestmark = pytest.mark.timeout(30)

AGENTS = ("robot_0", "robot_1", "robot_2")


def sample(commit: int, x: float = 0.0, y: float = 0.0) -> Sample:
    return Sample(commit, x, y, 0.0, 0.0, 0.0)


# -- codec and action_age ------------------------------------------------------------------


@pytest.mark.parametrize("period", [0.05, 0.01, 1 / 3, 0.001, 2.5])
def test_every_commit_round_trips_through_its_stamp(period):
    codec = CommitCodec.from_seconds(period)
    for commit in (0, 1, 2, 19, 20, 21, 12345, 10**7):
        assert codec.commit(*codec.stamp(commit)) == commit


def test_a_stamp_between_commits_belongs_to_the_commit_before_it():
    codec = CommitCodec.from_seconds(0.05)
    assert codec.commit(1, 49_999_999) == 20
    assert codec.commit(1, 50_000_000) == 21
    with pytest.raises(ValueError, match="positive"):
        CommitCodec(0)


@pytest.mark.parametrize(
    ("age", "signal"),
    [
        (0, Stability.NORMAL),
        (1, Stability.NORMAL),
        (2, Stability.WARNING),
        (8, Stability.WARNING),
        (9, Stability.TRUNCATION),
        (40, Stability.TRUNCATION),
    ],
)
def test_stability_follows_the_papers_thresholds(age, signal):
    assert stability_of(age) is signal


def test_action_age_is_applied_minus_basis_per_agent():
    age = ActionAge.measure({"a": 10, "b": 7, "c": 1}, {"a": 11, "b": 11, "c": 11})
    assert dict(age.age) == {"a": 1, "b": 4, "c": 10}
    assert dict(age.stability) == {
        "a": Stability.NORMAL,
        "b": Stability.WARNING,
        "c": Stability.TRUNCATION,
    }
    assert age.mean == pytest.approx(5.0)
    assert age.signal is Stability.TRUNCATION
    waiting = ActionAge.waiting(("a", "b"))
    assert waiting.mean is None
    assert waiting.signal is Stability.WAITING
    with pytest.raises(TypeError):
        age.age["a"] = 3  # type: ignore[index]


# -- the board -----------------------------------------------------------------------------


def test_an_older_commit_is_never_a_response():
    board = CommitBoard(AGENTS)
    board.epoch(5)
    for agent in AGENTS:
        board.offer(agent, sample(5))
    assert board.wait(AGENTS, 0.1) is not None
    target = board.arm_next()
    assert target == 6
    board.offer("robot_0", sample(6, x=1.0))
    board.offer("robot_1", sample(6, x=2.0))
    assert board.wait(AGENTS, 0.05) is None  # robot_2 has nothing at 6 yet
    assert board.missing(AGENTS) == {"robot_2": 5}
    board.offer("robot_2", sample(7, x=3.0))
    board.offer("robot_0", sample(7, x=9.0))  # newer, but the response is the first >= target
    got = board.wait(AGENTS, 0.1)
    assert got is not None
    assert {a: (s.commit, s.x) for a, s in got.items()} == {
        "robot_0": (6, 1.0),
        "robot_1": (6, 2.0),
        "robot_2": (7, 3.0),
    }
    assert board.newest == 7
    assert board.arm_next() == 8


def test_an_observation_of_a_lower_commit_than_one_seen_is_ros_2():
    board = CommitBoard(AGENTS)
    board.epoch(1)
    board.offer("robot_0", sample(4))
    board.offer("robot_0", sample(2))
    board.arm_next()
    with pytest.raises(ContractViolation) as caught:
        board.wait(AGENTS, 1.0)
    assert caught.value.clause == "ROS-2"
    board.epoch(10)  # a reset starts clean
    assert board.wait((), 0.01) == {}


def test_commits_before_the_reset_commit_are_dropped_not_findings():
    board = CommitBoard(AGENTS)
    board.epoch(None)
    board.offer("robot_0", sample(50))
    board.epoch(60)
    board.offer("robot_0", sample(59))  # in flight from before the reset
    board.offer("robot_0", sample(60))
    got = board.wait(("robot_0",), 0.1)
    assert got is not None
    assert got["robot_0"].commit == 60
    assert board.stats.before_reset == 1


def test_a_reset_without_a_commit_takes_only_observations_received_after_it():
    board = CommitBoard(AGENTS)
    board.offer("robot_0", sample(3))
    board.epoch(None)
    assert board.wait(("robot_0",), 0.02) is None
    board.offer("robot_0", sample(0))  # a clock that restarted: allowed after a reset
    got = board.wait(("robot_0",), 0.1)
    assert got is not None
    assert got["robot_0"].commit == 0


def test_a_wait_is_bounded_by_its_timeout_on_the_steady_clock():
    board = CommitBoard(AGENTS)
    board.epoch(0)
    start = time.monotonic()
    assert board.wait(AGENTS, 0.2) is None
    assert 0.2 <= time.monotonic() - start < 1.0


def test_a_wait_wakes_when_the_response_arrives_from_another_thread():
    board = CommitBoard(AGENTS)
    board.epoch(0)
    target = board.arm_next()
    feeder = threading.Thread(
        target=lambda: [board.offer(a, sample(target)) for a in AGENTS], name="feeder"
    )
    start = time.monotonic()
    feeder.start()
    assert board.wait(AGENTS, 5.0) is not None
    assert time.monotonic() - start < 1.0
    feeder.join()


def test_poll_may_abort_a_wait_and_idle_triggers_resends():
    board = CommitBoard(AGENTS)
    board.epoch(0)
    board.arm_next()
    resent = []
    assert board.wait(AGENTS, 0.3, idle=0.05, on_idle=lambda: resent.append(1)) is None
    assert len(resent) >= 2
    assert board.stats.resends == len(resent)

    def dead() -> None:
        raise RuntimeError("sim gone")

    start = time.monotonic()
    with pytest.raises(RuntimeError, match="sim gone"):
        board.wait(AGENTS, 10.0, poll=dead)
    assert time.monotonic() - start < 1.0


def test_an_executor_failure_ends_every_wait():
    board = CommitBoard(AGENTS)
    board.epoch(0)
    board.fail(OSError("context destroyed"))
    with pytest.raises(OSError, match="context destroyed"):
        board.wait(AGENTS, 10.0)
    assert board.wait_newest(100, 10.0) is False


# -- the task ------------------------------------------------------------------------------


def test_observations_are_in_the_space_and_goals_are_seeded():
    task = GoalTask(TaskConfig(), AGENTS)
    samples = {a: Sample(0, 0.5 * i, -0.5 * i, 1.0, 0.1, -2.0) for i, a in enumerate(AGENTS)}
    first = task.reset(3, samples)
    goals = dict(task.goals)
    again = task.reset(3, samples)
    assert task.goals == goals
    assert task.reset(4, samples)
    assert task.goals != goals
    for agent in AGENTS:
        assert task.observation_space.contains(first[agent])
        np.testing.assert_array_equal(first[agent], again[agent])
    far = {a: Sample(0, 99.0, -99.0, 0.0, 9.0, 9.0) for a in AGENTS}  # off the arena: clipped
    assert task.observation_space.contains(task.observe("robot_0", far))


def test_reaching_the_goal_terminates_and_contact_is_penalised():
    config = TaskConfig()
    task = GoalTask(config, AGENTS)
    start = {a: Sample(0, -1.0 + i * 0.5, 0.0, 0.0, 0.0, 0.0) for i, a in enumerate(AGENTS)}
    task.reset(0, start)
    gx, gy = task.goals["robot_0"]
    moved = dict(start)
    moved["robot_0"] = Sample(1, gx, gy, 0.0, 0.0, 0.0)
    touching = 2 * config.robot_radius
    moved["robot_1"] = Sample(1, -0.5, 0.0, 0.0, 0.0, 0.0)
    moved["robot_2"] = Sample(1, -0.5 + touching, 0.0, 0.0, 0.0, 0.0)
    outcome = task.step(AGENTS, moved)
    assert outcome.terminations == {"robot_0": True, "robot_1": False, "robot_2": False}
    assert outcome.rewards["robot_0"] > config.goal_reward - config.step_cost - 1e-9
    assert outcome.contacts["robot_1"]
    assert outcome.contacts["robot_2"]
    assert outcome.rewards["robot_1"] <= -config.collision_penalty
    assert all(np.isfinite(r) for r in outcome.rewards.values())


@pytest.mark.parametrize("action", [5, -1, 1.5, "1", None])
def test_an_action_outside_the_table_is_refused(action):
    task = GoalTask(TaskConfig(), AGENTS)
    with pytest.raises(ValueError, match=r"an int in 0\.\.4"):
        task.command(action)
    assert task.command(np.int64(1)) == (MAX_LINEAR, 0.0)


# -- kinematics ----------------------------------------------------------------------------


def test_velocities_are_clipped_to_turtlebot_limits_and_walls_hold():
    arena = Arena(1, size=2.0)
    arena.reset(np.random.default_rng(0))
    for _ in range(400):
        arena.step(np.array([[5.0, 0.0]]), 0.05)
        pose = arena.pose(0)
        assert pose.v == MAX_LINEAR
        assert abs(pose.x) <= arena.limit + 1e-12
        assert abs(pose.y) <= arena.limit + 1e-12
    arena.step(np.array([[0.0, -99.0]]), 0.05)
    assert arena.pose(0).w == -MAX_ANGULAR


def test_robots_never_overlap():
    arena = Arena(3, size=3.0)
    arena.reset(np.random.default_rng(1))
    arena.xy = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 0.5]])
    arena.yaw = np.array([0.0, np.pi, -np.pi / 2])
    for _ in range(200):
        arena.step(np.array([[MAX_LINEAR, 0.0]] * 3), 0.05)
        for i in range(3):
            for j in range(i + 1, 3):
                gap = np.hypot(*(arena.xy[i] - arena.xy[j]))
                assert gap >= 2 * arena.radius - 1e-9


def test_placement_is_seeded_and_spaced():
    a, b = Arena(5), Arena(5)
    a.reset(np.random.default_rng(7))
    b.reset(np.random.default_rng(7))
    np.testing.assert_array_equal(a.xy, b.xy)
    gaps = [np.hypot(*(a.xy[i] - a.xy[j])) for i in range(5) for j in range(i + 1, 5)]
    assert min(gaps) >= 2 * a.radius + 0.2


# -- configuration -------------------------------------------------------------------------


def test_a_toml_config_for_an_external_graph_loads_into_typed_records(tmp_path):
    path = tmp_path / "gazebo.toml"
    path.write_text(
        """
robots = ["tb3_0", "tb3_1"]
observation_topic = "/{robot}/odom"
command_topic = "/{robot}/cmd_vel"
command_type = "geometry_msgs/msg/Twist"
commit_period = 0.1
reset_service = "/reset_world"
reset_type = "std_srvs/srv/Empty"
seed_parameter = ""
step_timeout = 3

[command_fields]
stamp = ""
linear = "linear.x"
angular = "angular.z"

[observation_qos]
reliability = "best_effort"
durability = "volatile"

[task]
arena_size = 5.0
max_steps = 300
actions = [[0.0, 0.0], [0.2, 0.0], [0.1, 1.0]]
""",
        encoding="utf-8",
    )
    config = load_config(path)
    assert config.robots == ("tb3_0", "tb3_1")
    assert config.step_timeout == 3.0
    assert config.command_fields.stamp == ""
    assert config.observation_qos.reliability == "best_effort"
    assert config.task.actions == ((0.0, 0.0), (0.2, 0.0), (0.1, 1.0))
    assert config.topic(config.observation_topic, "tb3_1") == "/tb3_1/odom"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("robotz = ['a']", "unknown key"),
        ("step_timeout = 'soon'", "step_timeout must be a number"),
        ("[observation_qos]\nreliability = 'sometimes'", "must be one of"),
        ("[task]\nactions = [[0.1]]", "must have 2 items"),
        ("step_timeout = -1", "must be positive"),
        ("robots = []", "distinct"),
        # a template without {robot} gave every agent robot_0's odometry (and commands), and the
        # check certified it: the topic exists, the graph check is satisfied
        ("observation_topic = '/model/robot_0/odometry'", "names one topic for every robot"),
        ("command_topic = '/cmd_vel'", "command_topic '/cmd_vel' names one topic for every"),
        (
            "[[joined_topics]]\ntopic = '/scan'\ntype = 'sensor_msgs/msg/LaserScan'\n"
            "fields = ['ranges[0]']",
            r"joined_topics\[0\]\.topic '/scan' names one topic",
        ),
        # a rclpy traceback at the first subscription before
        ("observation_topic = '/model/{Robot}/odometry'", "not a ROS topic name"),
        ("robots = ['robot_0', 'robot-2']", "stand in a topic name .*, got 'robot-2'"),
    ],
)
def test_a_bad_toml_config_names_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        load_config(path)


def test_the_sim_config_describes_its_connector_and_its_command_line():
    sim = SimConfig(robots=2, rate=50, faults=SimFaults(silent=("robot_1",), die_at=9))
    config = sim.connector(step_timeout=1.0)
    assert config.robots == ("robot_0", "robot_1")
    assert config.commit_period == pytest.approx(0.02)
    assert config.step_timeout == 1.0
    assert "--silent=robot_1" in sim.argv()
    assert "--die-at=9" in sim.argv()
    assert ConnectorConfig().commit_period == SimConfig().period
    with pytest.raises(ValueError, match="robots"):
        SimConfig(robots=0)


def test_the_ros_package_imports_without_rclpy_and_says_what_to_install():
    code = (
        "import sys\n"
        "sys.modules['rclpy'] = None\n"
        "import marlspec.ros\n"
        "from marlspec.ros import Ros2ParallelEnv, RosUnavailable\n"
        "try:\n"
        "    Ros2ParallelEnv()\n"
        "except RosUnavailable as err:\n"
        "    print(err)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=30, check=False
    )
    assert out.returncode == 0, out.stderr
    assert "install marlspec[ros]" in out.stdout
    assert len(out.stdout.strip().splitlines()) == 1


# -- service calls: a lost answer is asked again -------------------------------------------


class FakeFuture:
    def __init__(self, value: object) -> None:
        self.value = value
        self.callbacks: list = []
        self.finished = False

    def done(self) -> bool:
        return self.finished

    def result(self) -> object:
        return self.value

    def add_done_callback(self, callback) -> None:
        self.callbacks.append(callback)
        if self.finished:
            callback(self)

    def finish(self) -> None:
        self.finished = True
        for callback in self.callbacks:
            callback(self)


class FakeClient:
    """Answers request ``i`` as the scenario says: at once, when the next is sent, or never."""

    def __init__(self, plan: list[str]) -> None:
        self.plan = plan
        self.futures: list[FakeFuture] = []
        self.removed: list[FakeFuture] = []

    def service_is_ready(self) -> bool:
        return True

    def call_async(self, request: object) -> FakeFuture:
        for earlier, how in zip(self.futures, self.plan, strict=False):
            if how == "late" and not earlier.done():
                earlier.finish()
        future = FakeFuture(f"answer {len(self.futures)}")
        self.futures.append(future)
        if self.plan[len(self.futures) - 1] == "now":
            future.finish()
        return future

    def remove_pending_request(self, future: FakeFuture) -> None:
        self.removed.append(future)


@pytest.mark.parametrize(
    ("plan", "answer", "sent"),
    [
        (["now"], "answer 0", 1),
        (["never", "now"], "answer 1", 2),  # the first answer was lost: asked again
        (["late", "now"], "answer 1", 2),  # both answer: the newest request's answer counts
        (["late", "never"], "answer 0", 2),  # only the older one answers: used after a grace
    ],
)
def test_an_unanswered_service_request_is_sent_again(plan, answer, sent):
    from types import SimpleNamespace

    from marlspec.ros.bridge import Bridge

    client = FakeClient(plan)
    owner = SimpleNamespace(_stop=threading.Event())
    start = time.monotonic()
    got = Bridge._call(owner, client, object(), time.monotonic() + 5.0)
    assert got == answer
    assert len(client.futures) == sent
    assert time.monotonic() - start < 3.5
    assert all(f.done() or f in client.removed for f in client.futures)


def test_a_service_that_never_answers_gives_up_at_the_deadline():
    from types import SimpleNamespace

    from marlspec.ros.bridge import Bridge

    client = FakeClient(["never"] * 10)
    start = time.monotonic()
    got = Bridge._call(SimpleNamespace(_stop=threading.Event()), client, object(), start + 2.5)
    assert got is None
    assert 2.5 <= time.monotonic() - start < 3.5
    assert len(client.futures) == 3  # at 0, 1 and 2 s
    assert client.removed == client.futures
