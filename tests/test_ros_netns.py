"""Beyond one machine: the sim in one network namespace, the connector in another, joined by a veth
pair, DDS discovering across the two "hosts" (multicast on the subnet, or static unicast peers).

Runs where the machine allows it (root, ``ip netns``); skips, saying why, elsewhere. Each test
makes namespaces of its own (names carry this process's id, so a killed run's leftovers are
removed by the next run) and deletes them whatever happens. Fast DDS is held to UDPv4: both
namespaces share ``/dev/shm``, and its shared-memory transport would otherwise carry the data
past the veth pair.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from marlspec.ros import SimConfig, SimProcess
from marlspec.ros.testing import pid_alive

pytestmark = pytest.mark.timeout(120)

SIM = SimConfig(robots=2, rate=0, seed=3)
SUBNET = "10.213.0"
_OURS = re.compile(r"^marlspec-t(\d+)-[0-9a-f]+-[ab]$")

CONNECTOR = """
import json, sys
from marlspec.ros import Ros2ParallelEnv, SimConfig

sim = SimConfig(robots=2, rate=0, seed=3)
config = sim.connector(domain_id=int(sys.argv[1]), connect_timeout=20.0, step_timeout=5.0)
with Ros2ParallelEnv(config) as env:
    observations, _ = env.reset(seed=1)
    targets = []
    for i in range(5):
        env.step({a: (i + k) % 5 for k, a in enumerate(env.agents)})
        milestone = env.marlspec_extras()[0]
        targets.append([milestone.target, min(milestone.observed.values())])
print(json.dumps({"agents": sorted(observations), "targets": targets}))
"""


@dataclass(frozen=True)
class Hosts:
    """Two network namespaces joined by a veth pair: ``sim`` at .1, ``connector`` at .2."""

    sim: str
    connector: str
    sim_link: str
    connector_link: str

    sim_address = f"{SUBNET}.1"
    connector_address = f"{SUBNET}.2"

    def launcher(self, namespace: str) -> tuple[str, ...]:
        return ("ip", "netns", "exec", namespace)

    def received_packets(self) -> int:
        """Packets the connector's end of the veth pair received."""
        out = _ip("netns", "exec", self.connector, "cat", self.connector_statistics)
        return int(out)

    @property
    def connector_statistics(self) -> str:
        return f"/sys/class/net/{self.connector_link}/statistics/rx_packets"


def _ip(*args: str) -> str:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=False)
    if done.returncode != 0:
        raise OSError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")
    return done.stdout


def _remove_leftovers() -> None:
    """Delete the namespaces of earlier runs whose process is gone (killed before cleanup)."""
    for line in _ip("netns", "list").splitlines():
        name = line.split(" ", 1)[0]
        match = _OURS.match(name)
        if match and not pid_alive(int(match.group(1))):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False)


def _unavailable() -> str | None:
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "no iproute2 'ip' command"
    if os.geteuid() != 0:
        return "making network namespaces needs root (ip netns add)"
    return None


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    reason = _unavailable()
    if reason is not None:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:6]
    names = Hosts(
        sim=f"marlspec-t{os.getpid()}-{tag}-a",
        connector=f"marlspec-t{os.getpid()}-{tag}-b",
        sim_link=f"ms{tag}a",
        connector_link=f"ms{tag}b",
    )
    made: list[str] = []
    try:
        _remove_leftovers()
        for namespace in (names.sim, names.connector):
            _ip("netns", "add", namespace)
            made.append(namespace)
        _ip("link", "add", names.sim_link, "type", "veth", "peer", "name", names.connector_link)
        for namespace, link, address in (
            (names.sim, names.sim_link, names.sim_address),
            (names.connector, names.connector_link, names.connector_address),
        ):
            _ip("link", "set", link, "netns", namespace)
            _ip("-n", namespace, "addr", "add", f"{address}/24", "dev", link)
            _ip("-n", namespace, "link", "set", "lo", "up")
            _ip("-n", namespace, "link", "set", link, "up")
    except OSError as err:
        for namespace in made:
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True, check=False)
        subprocess.run(["ip", "link", "del", names.sim_link], capture_output=True, check=False)
        pytest.skip(f"this machine cannot make a veth pair between network namespaces: {err}")
    try:
        yield names
    finally:
        for namespace in made:  # deleting a namespace deletes its end of the veth pair
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True, check=False)
        left = _ip("netns", "list")
        assert names.sim not in left
        assert names.connector not in left


def _discovery(hosts: Hosts, mode: str, side: str) -> dict[str, str]:
    env = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    if mode == "subnet":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    else:  # unicast to the other host only: no multicast discovery leaves either namespace
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        peer = hosts.connector_address if side == "sim" else hosts.sim_address
        env["ROS_STATIC_PEERS"] = peer
    return env


def _connector(
    hosts: Hosts, script: str, domain: int, env: dict[str, str]
) -> subprocess.CompletedProcess[str]:
    """Run the connector script in the connector's namespace; its result."""
    return subprocess.run(
        [*hosts.launcher(hosts.connector), sys.executable, script, str(domain)],
        capture_output=True,
        text=True,
        env={**os.environ, "ROS_DOMAIN_ID": str(domain), **env},
        timeout=60,
        check=False,
    )


@pytest.mark.parametrize("mode", ["subnet", "static_peers"])
def test_the_connector_steps_a_sim_on_another_host_over_a_veth_pair(domain, hosts, tmp_path, mode):
    script = tmp_path / "connector.py"
    script.write_text(CONNECTOR)
    before = hosts.received_packets()
    sim = SimProcess(
        SIM,
        domain_id=domain,
        localhost=False,
        launcher=hosts.launcher(hosts.sim),
        environment=_discovery(hosts, mode, "sim"),
    )
    with sim.start():
        done = _connector(hosts, str(script), domain, _discovery(hosts, mode, "connector"))
        assert done.returncode == 0, done.stderr[-2000:]
        assert sim.poll() is None
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["agents"] == ["robot_0", "robot_1"]
    targets = result["targets"]
    assert all(observed >= target for target, observed in targets)
    assert [t for t, _ in targets] == list(range(targets[0][0], targets[0][0] + 5))
    # discovery and every message crossed the veth pair (not shared memory, not loopback)
    assert hosts.received_packets() - before > 10


def test_without_a_route_to_the_sim_the_connector_finds_no_graph(domain, hosts, tmp_path):
    # the control: the same sim, discovery kept on each host, nothing reaches the connector
    script = tmp_path / "connector.py"
    script.write_text(CONNECTOR.replace("connect_timeout=20.0", "connect_timeout=2.0"))
    local = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    sim = SimProcess(SIM, domain_id=domain, launcher=hosts.launcher(hosts.sim), environment=local)
    with sim.start():
        done = _connector(hosts, str(script), domain, local)
    assert done.returncode != 0
    assert "ROS-4" in done.stderr
