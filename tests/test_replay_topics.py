"""Ordinary bags replay through topic mappings: deterministic, storage-independent, documented."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test
from replay_bags import (
    COMMIT_MAPPING,
    ODOMETRY_MAPPING,
    T,
    commit_bag,
    float64,
    pose2d,
    rewrite,
    to_storage,
    write_bag,
    write_odometry,
)

from marlspec.cli import main
from marlspec.errors import ContractViolation
from marlspec.replay import (
    AgreementMeter,
    BagStep,
    LoggedActionAgent,
    RosbagReplayEnv,
    load_mapping,
    replay_bag,
)
from marlspec.trainer import Trainer


def _replay_steps(env):
    """Replay every episode in logged-action mode: ``(summary, every StepData)``."""
    seen = []

    class Probe:
        def after_step(self, data):
            seen.append(data)

    summary = Trainer(env, LoggedActionAgent(env), [Probe()]).run(env.num_episodes, seed=0)
    return summary, seen


@pytest.fixture(scope="module")
def odometry_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("odom") / "turtlebot"
    write_odometry(path, "sqlite3", seconds=4.0)
    return path


@pytest.fixture(scope="module")
def odometry_result(odometry_bag):
    return replay_bag(odometry_bag, ODOMETRY_MAPPING)


def test_an_ordinary_odometry_bag_replays_with_the_example_mapping(odometry_result):
    result = odometry_result
    assert result.findings == ()
    assert result.report().passed
    # 120 /odom boundaries; the first comes before any /tf, so 119 boundaries and 118 steps
    assert result.transitions == 118
    assert result.episodes == 1
    assert result.storage == "sqlite3"
    assert result.kind == "topics"


def test_the_digest_is_the_same_on_every_run(odometry_bag, odometry_result):
    assert replay_bag(odometry_bag, ODOMETRY_MAPPING).digest == odometry_result.digest


def test_the_digest_is_the_same_for_the_mcap_copy_of_the_bag(
    tmp_path, odometry_bag, odometry_result
):
    copy = to_storage(odometry_bag, tmp_path / "as_mcap", "mcap")
    result = replay_bag(copy, ODOMETRY_MAPPING)
    assert result.storage == "mcap"
    assert result.digest == odometry_result.digest
    back = to_storage(copy, tmp_path / "back_to_sqlite3", "sqlite3")
    assert replay_bag(back, ODOMETRY_MAPPING).digest == odometry_result.digest


def test_the_same_drive_recorded_by_jazzy_into_mcap_replays_alike(tmp_path, odometry_result):
    path = tmp_path / "jazzy"
    write_odometry(path, "mcap", seconds=4.0)
    assert replay_bag(path, ODOMETRY_MAPPING).digest == odometry_result.digest


def test_a_single_storage_file_replays_like_its_bag_directory(
    tmp_path, odometry_bag, odometry_result
):
    copy = to_storage(odometry_bag, tmp_path / "as_mcap", "mcap")
    assert replay_bag(copy / "as_mcap.mcap", ODOMETRY_MAPPING).digest == odometry_result.digest


def test_ties_in_log_time_are_broken_by_the_data_not_the_write_order(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    messages = []
    for k in range(20):
        t = 1_000_000 + k * 10_000_000
        messages.append(("/pose", "geometry_msgs/msg/Pose2D", t, pose2d(k, 0)))
        messages.append(("/pose", "geometry_msgs/msg/Pose2D", t, pose2d(k, 1)))  # same time
        messages.append(("/reward", "std_msgs/msg/Float64", t, float64(k)))
    write_bag(a, messages)
    write_bag(b, list(reversed(messages)))
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        "[step]\nrule='driver'\ntopic='/reward'\n[agents.r]\n"
        "[[agents.r.observation]]\ntopic='/pose'\nfields=['x','y']\n",
        encoding="utf-8",
    )
    first, second = replay_bag(a, mapping), replay_bag(b, mapping)
    assert first.transitions == second.transitions == 19
    assert first.digest == second.digest
    reversed_ties = rewrite(a, tmp_path / "c", "sqlite3", reverse_ties=True)
    assert replay_bag(reversed_ties, mapping).digest == first.digest


def test_the_replay_env_is_a_pettingzoo_parallel_env(odometry_bag):
    env = RosbagReplayEnv(odometry_bag, ODOMETRY_MAPPING)
    parallel_api_test(env, num_cycles=200)


def test_observations_actions_and_rewards_follow_the_sampling_rules(odometry_bag):
    env = RosbagReplayEnv(odometry_bag, ODOMETRY_MAPPING)
    assert env.possible_agents == ["robot"]
    assert env.observation_space("robot").shape == (6,)
    assert env.action_space("robot").shape == (2,)
    obs, _ = env.reset(seed=0)
    reset_extras = env.marlspec_extras()[0]
    # boundary 1 (the second /odom): odom pose of step 1, /tf of step 0 (the last one before)
    dt = 1 / 30
    x0 = 0.2 * dt
    assert obs["robot"][0] == pytest.approx(x0 + 0.2 * dt * math.cos(0.3 * dt))
    assert obs["robot"][4] == pytest.approx(x0)  # the /tf translation lags one boundary
    logged = env.logged_actions()["robot"]
    assert logged.tolist() == pytest.approx([0.2, 0.3])
    nxt, rewards, terms, truncs, _ = env.step({"robot": logged})
    step_extras = env.marlspec_extras()[0]
    assert isinstance(step_extras, BagStep)
    assert step_extras.log_time_ns - reset_extras.log_time_ns == pytest.approx(1e9 / 30, abs=2)
    assert rewards["robot"] == pytest.approx(math.dist(obs["robot"][:2], nxt["robot"][:2]))
    assert rewards["robot"] == pytest.approx(0.2 * dt, rel=1e-3)
    assert terms == {"robot": False}
    assert truncs == {"robot": False}


def test_the_last_step_of_an_episode_truncates(tmp_path, odometry_bag):
    text = ODOMETRY_MAPPING.read_text(encoding="utf-8").replace("steps = 300", "steps = 50")
    mapping = tmp_path / "short.toml"
    mapping.write_text(text, encoding="utf-8")
    env = RosbagReplayEnv(odometry_bag, mapping)
    assert env.num_episodes == 3  # 118 steps: 50 + 50 + 18
    assert env.num_steps == 118
    env.reset(options={"episode": 2})
    for step in range(18):
        _, _, _, truncs, _ = env.step({"robot": env.logged_actions()["robot"]})
        assert truncs["robot"] is (step == 17)
    assert env.agents == []


def test_commit_mappings_sum_rewards_and_carry_the_commit(tmp_path):
    bag = commit_bag(tmp_path / "two", range(10))
    mapping = tmp_path / "m.toml"
    mapping.write_text(COMMIT_MAPPING, encoding="utf-8")
    env = RosbagReplayEnv(bag, mapping)
    summary, seen = _replay_steps(env)
    assert summary.ok
    assert summary.steps == 9
    first = seen[0]
    assert first.rewards == {"robot_0": 1.0, "robot_1": 0.75}
    assert first.observations["robot_1"].tolist() == [1.0, 0.0]
    assert first.next_observations["robot_0"].tolist() == [1.0, -1.0, 0.0]
    # the command sent during step 0 (after commit 0, before commit 1)
    assert first.actions["robot_1"].tolist() == pytest.approx([0.0, 1.0])
    assert first.extras[BagStep].commit == 1
    assert [d.extras[BagStep].commit for d in seen] == list(range(1, 10))
    assert env.findings == ()


def test_the_period_rule_samples_at_fixed_log_times(tmp_path):
    messages = [
        ("/pose", "geometry_msgs/msg/Pose2D", 1_000_000_000 + k * 30_000_000, pose2d(k, 0))
        for k in range(34)
    ]  # 0 .. 0.99 s
    bag = write_bag(tmp_path / "p", messages)
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        "[step]\nrule='period'\nperiod=0.1\n[agents.r]\n"
        "[[agents.r.observation]]\ntopic='/pose'\nfields=['x']\n",
        encoding="utf-8",
    )
    env = RosbagReplayEnv(bag, mapping)
    obs, _ = env.reset()
    xs = [obs["r"][0]]
    while env.agents:
        obs, *_ = env.step({"r": 0})
        xs.append(obs["r"][0])
    # boundaries at 0.0, 0.1, ..., 0.9 s: the latest message at or before each (30 ms apart)
    assert xs == [0, 3, 6, 10, 13, 16, 20, 23, 26, 30]


def test_evaluation_mode_measures_agreement_with_the_logged_actions(tmp_path, odometry_bag):
    agent_file = tmp_path / "agents.py"
    agent_file.write_text(
        "import numpy as np\n"
        "class Forward:\n"
        "    def get_action(self, request):\n"
        "        return {a: np.array([0.2, 0.0]) for a in request.agents}\n",
        encoding="utf-8",
    )
    from marlspec.conformance.targets import load_target

    agent = load_target(f"{agent_file}:Forward")()
    result = replay_bag(odometry_bag, ODOMETRY_MAPPING, agent=agent)
    agreement = result.agreement["robot"]
    assert agreement.steps == 118
    assert agreement.agreed == 0
    assert agreement.mean_abs_error == pytest.approx(0.15)  # |0.3 - 0| / 2 components
    assert result.mode == "evaluation"


def test_the_cli_prints_the_digest_and_agreement_as_json(
    tmp_path, odometry_bag, odometry_result, capsys
):
    agent_file = tmp_path / "agents.py"
    agent_file.write_text(
        "import numpy as np\n"
        "def logged_like():\n"
        "    class A:\n"
        "        def get_action(self, request):\n"
        "            return {a: np.array([0.2, 0.3]) for a in request.agents}\n"
        "    return A()\n",
        encoding="utf-8",
    )
    code = main(["replay", str(odometry_bag), "--mapping", str(ODOMETRY_MAPPING), "--json", "-"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["verdict"] == "pass"
    assert out["digest"] == odometry_result.digest
    assert out["transitions"] == 118
    assert {c["name"] for c in out["checks"]} >= {"BAG-1", "TC-2", "SP-1", "EV-2"}
    code = main(
        [
            "replay",
            str(odometry_bag),
            "--mapping",
            str(ODOMETRY_MAPPING),
            "--agent",
            f"{agent_file}:logged_like",
            "--json",
            "-",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["mode"] == "evaluation"
    assert out["agreement"]["robot"]["rate"] == 1.0


def test_the_cli_human_output_names_the_transitions_and_digest(
    odometry_bag, odometry_result, capsys
):
    code = main(["replay", str(odometry_bag), "--mapping", str(ODOMETRY_MAPPING)])
    err = capsys.readouterr().err
    assert code == 0
    assert "118 transition(s) in 1 episode(s), logged mode, sqlite3 storage" in err
    assert f"StepData digest: {odometry_result.digest}" in err


def test_agreement_counts_discrete_actions_exactly():
    from marlspec.contracts.extras import Extras
    from marlspec.contracts.records import StepData

    meter = AgreementMeter()
    for taken in (0, 0, 1):
        meter.after_step(
            StepData(
                0,
                0,
                ("a",),
                {"a": 0},
                {"a": taken},
                {"a": 0.0},
                {"a": False},
                {"a": False},
                {"a": {}},
                {"a": 0},
                ("a",),
                extras=Extras([BagStep(0, None, {"a": 0})]),
            )
        )
    result = meter.results()["a"]
    assert (result.steps, result.agreed, result.mean_abs_error) == (3, 2, pytest.approx(1 / 3))


def test_a_reward_function_target_is_called_per_step(tmp_path, odometry_bag):
    module = tmp_path / "rewards.py"
    module.write_text("def speed(agent, obs, action, nxt):\n    return float(action[0])\n", "utf-8")
    text = ODOMETRY_MAPPING.read_text(encoding="utf-8").replace(
        'reward = { function = "observation_delta_norm", components = [0, 1] }',
        f'reward = {{ function = "{module}:speed" }}',
    )
    mapping = tmp_path / "m.toml"
    mapping.write_text(text, encoding="utf-8")
    env = RosbagReplayEnv(odometry_bag, load_mapping(mapping))
    env.reset()
    _, rewards, *_ = env.step({"robot": np.zeros(2)})
    assert rewards["robot"] == pytest.approx(0.2)


def _stamp(commit: int, period_ns: int = 50_000_000):
    ns = commit * period_ns
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(commit: int):
    return T["std_msgs/msg/Header"](stamp=_stamp(commit), frame_id="odom")


def _vector(x: float = 0.0):
    return T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0)


def _odom(commit: int, x: float):
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    covariance = np.zeros(36, dtype=np.float64)
    return T["nav_msgs/msg/Odometry"](
        header=_header(commit),
        child_frame_id="base_footprint",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=covariance),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vector(), angular=_vector()),
            covariance=covariance,
        ),
    )


def _command(target: int, v: float):
    return T["geometry_msgs/msg/TwistStamped"](
        header=_header(target),
        twist=T["geometry_msgs/msg/Twist"](linear=_vector(v), angular=_vector()),
    )


TARGET_MAPPING = """
[step]
rule = "target"
topic = "/robot_0/cmd_vel"
period = 0.05
{agents}
"""


def _target_agents(robots):
    return "".join(
        f"[agents.{r}]\n[[agents.{r}.observation]]\ntopic = '/{r}/odom'\n"
        "fields = ['header.stamp.sec', 'header.stamp.nanosec', 'pose.pose.position.x']\n"
        f"[[agents.{r}.action]]\ntopic = '/{r}/cmd_vel'\nfields = ['twist.linear.x']\n"
        for r in robots
    )


def test_the_target_rule_matches_every_source_by_the_commit_of_its_stamp(tmp_path):
    """Commands stamped with their target commit drive the steps (a resend is no new step);
    each observation is the first message of the target's commit or later, whatever its log
    time: the connector's commit milestone, offline."""
    messages = []
    t = 1_000_000_000
    for commit in range(0, 8):
        t += 10_000_000
        for r in ("robot_0", "robot_1"):
            if (r, commit) == ("robot_1", 4):
                continue  # robot_1 misses commit 4: its response to target 4 is commit 5
            messages.append((f"/{r}/odom", "nav_msgs/msg/Odometry", t, _odom(commit, commit + 0.5)))
        if commit in (1, 2, 3, 4, 6):
            for r in ("robot_0", "robot_1"):
                messages.append(
                    (f"/{r}/cmd_vel", "geometry_msgs/msg/TwistStamped", t, _command(commit, commit))
                )
            if commit == 2:  # a resend of target 2, later in log time
                messages.append(
                    ("/robot_0/cmd_vel", "geometry_msgs/msg/TwistStamped", t + 1, _command(2, 9.0))
                )
    bag = write_bag(tmp_path / "target", sorted(messages, key=lambda m: m[2]))
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        TARGET_MAPPING.format(agents=_target_agents(("robot_0", "robot_1"))), encoding="utf-8"
    )
    env = RosbagReplayEnv(bag, mapping)
    summary, seen = _replay_steps(env)
    assert summary.ok
    assert env.findings == ()
    # boundaries: targets 1, 2, 3, 4, 6 (the resend of 2 is not one)
    assert [d.extras[BagStep].commit for d in seen] == [2, 3, 4, 6]

    def commit_of(obs):
        return (int(obs[0]) * 1_000_000_000 + int(obs[1])) // 50_000_000

    assert [commit_of(d.observations["robot_0"]) for d in seen] == [1, 2, 3, 4]
    assert [commit_of(d.next_observations["robot_1"]) for d in seen] == [2, 3, 5, 6]
    assert [d.next_observations["robot_1"][2] for d in seen] == [2.5, 3.5, 5.5, 6.5]
    # the logged action of a step is the command for its target (the first one sent)
    assert [d.actions["robot_0"].tolist() for d in seen] == [[2.0], [3.0], [4.0], [6.0]]


def test_the_target_rule_reports_commits_that_go_back(tmp_path):
    messages = []
    for k, commit in enumerate((1, 2, 3, 2, 4, 5)):
        t = 1_000_000_000 + k * 10_000_000
        messages.append(("/robot_0/odom", "nav_msgs/msg/Odometry", t, _odom(commit, commit)))
        messages.append(
            ("/robot_0/cmd_vel", "geometry_msgs/msg/TwistStamped", t, _command(commit, commit))
        )
    bag = write_bag(tmp_path / "back", messages)
    mapping = tmp_path / "m.toml"
    mapping.write_text(TARGET_MAPPING.format(agents=_target_agents(("robot_0",))), encoding="utf-8")
    env = RosbagReplayEnv(bag, mapping)
    assert {f.clause for f in env.findings} == {"BAG-5"}
    messages = [f.message for f in env.findings]
    assert any("target commit on /robot_0/cmd_vel goes back to 2" in m for m in messages)
    assert env.num_steps == 4  # targets 1, 2, 3, 4, 5: the late 2 is skipped


def test_the_target_rule_needs_a_stamp_on_every_topic(tmp_path, capsys):
    messages = [
        ("/robot_0/odom", "geometry_msgs/msg/Pose2D", 1_000 + k, pose2d(k, 0)) for k in range(3)
    ] + [
        ("/robot_0/cmd_vel", "geometry_msgs/msg/TwistStamped", 2_000 + k, _command(k, k))
        for k in range(3)
    ]
    bag = write_bag(tmp_path / "nostamp", messages)
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        "[step]\nrule='target'\ntopic='/robot_0/cmd_vel'\nperiod=0.05\n[agents.robot_0]\n"
        "[[agents.robot_0.observation]]\ntopic='/robot_0/odom'\nfields=['x']\n",
        encoding="utf-8",
    )
    code = main(["replay", str(bag), "--mapping", str(mapping), "--json", "-"])
    report = json.loads(capsys.readouterr().out)
    assert code == 1
    messages = [f["message"] for f in report["violations"] if f["clause"] == "BAG-2"]
    assert len(messages) == 1, messages
    assert "target rule commit stamp: /robot_0/odom" in messages[0]
    assert "no field 'header'" in messages[0]


@st.composite
def _commit_topics(draw):
    """Per-topic messages ``(commit, value)`` in publish order: odometry with increasing
    commits (some skipped), commands with non-decreasing targets (repeats are resends)."""
    robots = ("robot_0", "robot_1")[: draw(st.integers(1, 2))]
    topics = {}
    for robot in robots:
        commits = sorted(draw(st.sets(st.integers(0, 24), min_size=1, max_size=12)))
        topics[f"/{robot}/odom"] = [(c, float(draw(st.integers(-50, 50)))) for c in commits]
        targets = sorted(draw(st.lists(st.integers(0, 24), min_size=1, max_size=12)))
        topics[f"/{robot}/cmd_vel"] = [(c, float(draw(st.integers(-50, 50)))) for c in targets]
    return robots, topics


def _oracle(robots, topics):
    """The target rule by its definition: ``[(commit, obs, action, next_obs)]`` or None."""

    def first_at_or_after(topic, commit):
        return next((v for c, v in topics[topic] if c >= commit), None)

    boundaries = sorted({c for c, _ in topics["/robot_0/cmd_vel"]})
    rows = []
    for k, commit in enumerate(boundaries):
        obs = {r: first_at_or_after(f"/{r}/odom", commit) for r in robots}
        act = {r: first_at_or_after(f"/{r}/cmd_vel", commit) for r in robots}
        if None in obs.values() or (k > 0 and None in act.values()):
            break
        rows.append((commit, obs, act))
    return [
        (rows[t + 1][0], rows[t][1], rows[t + 1][2], rows[t + 1][1]) for t in range(len(rows) - 1)
    ]


@settings(max_examples=40, deadline=None)
@given(case=_commit_topics(), shuffle=st.randoms(use_true_random=False))
def test_the_target_rule_agrees_with_its_definition(tmp_path_factory, case, shuffle):
    """Whatever the interleaving of topics in log time, every step is what the rule says."""
    robots, topics = case
    messages = []
    for topic, published in topics.items():  # each topic on a clock of its own: any interleaving
        t = 1_000_000_000
        for commit, value in published:
            t += shuffle.randint(1, 30_000_000)
            kind, message = (
                ("nav_msgs/msg/Odometry", _odom(commit, value))
                if topic.endswith("odom")
                else ("geometry_msgs/msg/TwistStamped", _command(commit, value))
            )
            messages.append((topic, kind, t, message))
    messages.sort(key=lambda m: m[2])
    bag = write_bag(tmp_path_factory.mktemp("prop") / "bag", messages)
    mapping = tmp_path_factory.mktemp("map") / "m.toml"
    agents = "".join(
        f"[agents.{r}]\n[[agents.{r}.observation]]\ntopic = '/{r}/odom'\n"
        "fields = ['pose.pose.position.x']\n"
        f"[[agents.{r}.action]]\ntopic = '/{r}/cmd_vel'\nfields = ['twist.linear.x']\n"
        for r in robots
    )
    mapping.write_text(TARGET_MAPPING.format(agents=agents), encoding="utf-8")
    expected = _oracle(robots, topics)
    if not expected:
        with pytest.raises(ContractViolation) as err:
            RosbagReplayEnv(bag, mapping)
        assert [f.clause for f in err.value.findings] == ["BAG-4"]
        return
    env = RosbagReplayEnv(bag, mapping)
    assert env.findings == ()
    observations, _ = env.reset(seed=0)
    got = []
    while env.agents:
        actions = dict(env.logged_actions())
        next_observations, *_ = env.step(actions)
        got.append(
            (
                env.marlspec_extras()[0].commit,
                {r: float(observations[r][0]) for r in robots},
                {r: float(actions[r][0]) for r in robots},
                {r: float(next_observations[r][0]) for r in robots},
            )
        )
        observations = next_observations
    assert got == expected
