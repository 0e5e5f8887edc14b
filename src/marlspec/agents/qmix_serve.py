"""The learner process of QMIX's ``process`` placement (``python -m marlspec.agents.qmix_serve``).

:class:`~.qmix_process.ProcessLearner` starts it with two pipes and the shared acting parameters'
file descriptor; this module is what runs on the other side: it imports torch and warms it up,
says ``ready``, then takes the agent's learning state (:class:`LearnerStart`), finished episodes
and update requests, and publishes each update's result into the shared double buffer. Messages
both ways are plain pickles (:func:`send`, :func:`recv`).
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from .qmix_buffer import Episode, EpisodeBuffer
from .qmix_config import QMIXConfig
from .qmix_errors import TorchUnavailable
from .qmix_shared import DONE, DROPPED, RUNNING, Layout, SharedActingParams
from .qmix_update import QMIXUpdater

try:
    import torch
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

__all__ = ["LearnerStart", "main", "recv", "send", "serve"]


@dataclass(frozen=True)
class LearnerStart:
    """What the learner process is started from (a snapshot of the agent's learning side)."""

    updater_class: type[QMIXUpdater]
    config: QMIXConfig
    dims: tuple[int, int, int]
    """``input_dim``, ``n_agents``, ``n_actions``."""
    state_dim: int | None
    device: str
    learning_state: dict[str, Any]
    episodes: tuple[Episode, ...]
    layout: Layout
    threads: int
    seed: int


def send(conn: Connection, message: object) -> None:
    """Send ``message`` as a plain pickle."""
    # plain pickle: multiprocessing's own pickler would hand torch tensors over as shared
    # storage through a resource-sharer server this process pair does not have
    conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))


def recv(conn: Connection) -> Any:
    """Receive one message sent by :func:`send`."""
    return pickle.loads(conn.recv_bytes())  # noqa: S301 - our own learner process's pipe


def _report(replies: Connection, err: BaseException) -> None:
    text = "".join(traceback.format_exception(err))
    try:
        send(replies, ("error", err))
    except Exception:  # an exception that does not pickle: send its text
        send(replies, ("error", RuntimeError(f"{type(err).__name__}: {err}\n{text}")))


def _warm_up() -> None:
    """One tiny update, so that what torch imports and initialises on first use (the
    optimiser's dynamo hooks, autograd's engine: seconds here) is done before ``ready``."""
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    cell = torch.nn.GRUCell(4, 4)
    params = [*net.parameters(), *cell.parameters()]
    optimiser = torch.optim.RMSprop(params, lr=1e-3)
    loss = net(cell(torch.ones(2, 4), torch.zeros(2, 4))).pow(2).sum()
    optimiser.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, 1.0)
    optimiser.step()


def serve(jobs: Connection, replies: Connection, fd: int, nice: int = 0) -> int:
    """The learner process's loop: updates on request until ``close`` or the end of input."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the agent's to handle
    try:
        if nice:
            os.nice(nice)
        _warm_up()
        send(replies, ("ready", None))  # torch is imported and warm
        try:
            kind, info = recv(jobs)
        except EOFError:
            return 0  # the agent is gone
        if kind != "start":
            return 0  # closed before it learned anything
        start: LearnerStart = info
        torch.set_num_threads(start.threads)
        updater = start.updater_class(start.config, *start.dims, start.device)
        updater.load_learning_state(start.learning_state, start.state_dim)
        shared = SharedActingParams.attach(fd, start.layout)
        buffer = EpisodeBuffer(start.config.buffer_size)
        for episode in start.episodes:
            buffer.add(episode)
        rng = np.random.default_rng([start.seed, 3])
        while True:
            try:
                messages = [recv(jobs)]
                while jobs.poll():
                    messages.append(recv(jobs))
            except EOFError:
                return 0  # the agent is gone
            requests, reply_state, closing = [], False, False
            for kind, payload in messages:
                if kind == "episode":
                    buffer.add(payload)
                elif kind == "update":
                    requests.append(int(payload))
                elif kind == "fetch":
                    reply_state = True
                elif kind == "close":
                    closing = True
            if requests:
                shared.header[DROPPED] += len(requests) - 1
                shared.header[RUNNING] = 1
                started = time.perf_counter()
                updater.update(buffer.sample(rng, start.config.batch_size), requests[-1])
                shared.publish(updater.agent_net)
                seconds = time.perf_counter() - started
                shared.header[RUNNING] = 0
                shared.header[DONE] += 1
                send(replies, ("progress", seconds))
            if reply_state or closing:
                send(replies, ("state", updater.learning_state()))
            if closing:
                return 0
    except BaseException as err:
        _report(replies, err)
        return 1


def main(argv: list[str]) -> int:
    """``python -m marlspec.agents.qmix_serve JOBS_FD REPLIES_FD SHARED_FD NICE``."""
    jobs_fd, replies_fd, shared_fd, nice = (int(a) for a in argv)
    jobs = Connection(jobs_fd, writable=False)
    replies = Connection(replies_fd, readable=False)
    try:
        return serve(jobs, replies, shared_fd, nice)
    except BrokenPipeError:
        return 0  # the agent went while we were replying


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
