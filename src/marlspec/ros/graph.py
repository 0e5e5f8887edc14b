"""ROS-4: does the graph offer what the configuration names? (start-up checks of the connector)

ROS 2 never fails on a wrong topic name or type: the subscription simply receives nothing. The
:class:`GraphInspector` looks at the graph the connector's node sees and turns each mismatch into
a ROS-4 finding that names the topic, what was expected and what the graph offers instead.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId

from ._deps import ros_module
from .config import ConnectorConfig
from .errors import RosGraphError

__all__ = ["GraphInspector"]

_POLL = 0.02
_HIDDEN_SERVICES = (
    "_parameters",
    "_parameter_types",
    "_parameters_atomically",
    "get_type_description",
)


def _policy(value: Any) -> str:
    """A QoS policy by its name (``transient_local``), not its number."""
    return str(getattr(value, "name", value)).lower()


class GraphInspector:
    """Checks the graph against the configuration, from the connector's own node.

    Args:
        node: the connector's node.
        config: the configuration.
        observation_topics: the observation topic of each robot.
        command_topics: the command topic of each robot.
        publishers: the command publisher of each robot.
        clients: the service clients, by the name the configuration gives them (``None``: not
            configured).
    """

    def __init__(
        self,
        node: Any,
        config: ConnectorConfig,
        observation_topics: Mapping[AgentId, str],
        command_topics: Mapping[AgentId, str],
        publishers: Mapping[AgentId, Any],
        clients: Mapping[str, Any],
        joined_topics: Mapping[str, tuple[AgentId, str]] | None = None,
    ) -> None:
        self.node = node
        self.joined_topics = joined_topics or {}
        """Each joined topic's robot and type (``joined.py``): each needs a publisher of it."""
        self.config = config
        self.observation_topics = observation_topics
        self.command_topics = command_topics
        self.publishers = publishers
        self.clients = clients

    def findings(self, *, final: bool) -> list[Finding]:
        """ROS-4 findings about the graph now; with ``final`` also for what has not appeared.

        Without ``final`` only definite mismatches are reported (a topic published or subscribed
        with another type, incompatible QoS), since discovery may still be in progress.
        """
        found = (
            self._observation_findings(final=final)
            + self._joined_findings(final=final)
            + self._command_findings(final=final)
        )
        if final:
            for name, client in self.clients.items():
                if client is not None and not client.service_is_ready():
                    found.append(
                        Finding(
                            "ROS-4",
                            f"the service for {name} is not available ("
                            + self._servers_of(client.srv_name)
                            + "); "
                            + self._services_note(),
                        )
                    )
        return found

    def _observation_findings(self, *, final: bool) -> list[Finding]:
        config = self.config
        expected = config.observation_type
        found: list[Finding] = []
        for robot, topic in self.observation_topics.items():
            infos = self.node.get_publishers_info_by_topic(topic)
            typed = [i for i in infos if i.topic_type == expected]
            if infos and not typed:
                kinds = ", ".join(sorted({i.topic_type for i in infos}))
                message = (
                    f"{topic} is published as {kinds}, the configuration expects {expected} "
                    "(observation_type)"
                )
            elif typed and not self._qos_compatible(typed):
                offered = {_policy(i.qos_profile.reliability) for i in typed}
                offered |= {_policy(i.qos_profile.durability) for i in typed}
                qos = config.observation_qos
                message = (
                    f"{topic} is published with QoS {sorted(offered)}, which the configured "
                    f"observation_qos ({qos.reliability}, {qos.durability}) cannot receive; "
                    "request volatile/best_effort in observation_qos"
                )
            elif final and not infos:
                message = f"nothing publishes {topic} ({expected}); " + self._similar(expected)
            else:
                continue
            found.append(Finding("ROS-4", message, agent=robot))
        return found

    def _joined_findings(self, *, final: bool) -> list[Finding]:
        found: list[Finding] = []
        for topic, (robot, expected) in self.joined_topics.items():
            infos = self.node.get_publishers_info_by_topic(topic)
            if infos and not any(i.topic_type == expected for i in infos):
                kinds = ", ".join(sorted({i.topic_type for i in infos}))
                message = (
                    f"{topic} is published as {kinds}, the configuration expects {expected} "
                    "(joined_topics)"
                )
            elif final and not infos:
                message = f"nothing publishes {topic} ({expected}, joined_topics)"
            else:
                continue
            found.append(Finding("ROS-4", message, agent=robot))
        return found

    def _command_findings(self, *, final: bool) -> list[Finding]:
        config = self.config
        found: list[Finding] = []
        for robot, topic in self.command_topics.items():
            infos = self.node.get_subscriptions_info_by_topic(topic)
            kinds = {i.topic_type for i in infos}
            if kinds and config.command_type not in kinds:
                message = (
                    f"{topic} is subscribed as {', '.join(sorted(kinds))}, the configuration "
                    f"publishes {config.command_type} (command_type)"
                )
            elif final and self.publishers[robot].get_subscription_count() == 0:
                message = (
                    f"nothing subscribes {topic} ({config.command_type}): commands would be lost"
                )
            else:
                continue
            found.append(Finding("ROS-4", message, agent=robot))
        return found

    def _qos_compatible(self, infos: list[Any]) -> bool:
        qos_module = ros_module("rclpy.qos")
        reliable = qos_module.ReliabilityPolicy.RELIABLE
        transient = qos_module.DurabilityPolicy.TRANSIENT_LOCAL
        want = self.config.observation_qos
        for info in infos:
            qos = info.qos_profile
            if want.reliability == "reliable" and qos.reliability != reliable:
                continue
            if want.durability == "transient_local" and qos.durability != transient:
                continue
            return True
        return False

    def _similar(self, kind: str) -> str:
        published = sorted(
            name
            for name, kinds in self.node.get_topic_names_and_types()
            if kind in kinds
            and any(i.topic_type == kind for i in self.node.get_publishers_info_by_topic(name))
        )
        if published:
            shown = ", ".join(published[:8])
            return f"topics of that type in the graph: {shown} (observation_topic?)"
        return "no topic of that type is in the graph (is the sim running, in this ROS_DOMAIN_ID?)"

    def _servers_of(self, service: str) -> str:
        """What the graph has of ``service``: servers, or only clients (ours among them)."""
        servers, clients = self.node.count_services(service), self.node.count_clients(service)
        if servers:
            return f"{service} has {servers} server(s), which have not matched our client yet"
        others = clients - 1
        return f"{service} has no server; its clients: ours" + (
            f" and {others} other(s)" if others > 0 else ""
        )

    def _services_note(self) -> str:
        """The services that have a server (a name with only clients, ours too, is left out)."""
        names = sorted(
            name
            for name, _ in self.node.get_service_names_and_types()
            if not name.endswith(_HIDDEN_SERVICES) and self.node.count_services(name) > 0
        )
        return f"services with a server in the graph: {', '.join(names[:8]) or 'none'}"

    def await_graph(
        self, timeout: float, stop: threading.Event, poll: Callable[[], None] | None = None
    ) -> None:
        """Wait until the graph offers everything the configuration names.

        Raises:
            RosGraphError: at once for a definite mismatch (a wrong type, incompatible QoS), or
                when something is still missing after ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        while True:
            found = self.findings(final=False)
            if found:
                raise RosGraphError(found)
            if not self.findings(final=True):
                return
            if time.monotonic() >= deadline or stop.is_set():
                raise RosGraphError(self.findings(final=True))
            if poll is not None:
                poll()
            stop.wait(_POLL)
