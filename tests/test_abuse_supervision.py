"""Abuse of the checker's supervision: signals, envs that start processes, envs that flood.

Each test runs the real CLI in a subprocess on a small hostile env written to ``tmp_path``; the
env writes the process ids it wants watched to a file, and the test asserts on exit codes,
clause IDs and which processes are left.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

HEADER = f"""
import os, subprocess, sys, time
from pathlib import Path
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv
PIDS = Path(__file__).with_name("pids")

def note(pid):
    with PIDS.open("a") as f:
        f.write(f"{{pid}}\\n")
"""


def write_env(tmp_path: Path, body: str) -> str:
    path = tmp_path / "hostile_env.py"
    path.write_text(HEADER + body, encoding="utf-8")
    return f"{path}:Env"


def cli_env(tmp_path: Path) -> dict[str, str]:
    tmp = tmp_path / "tmp"
    tmp.mkdir(exist_ok=True)
    return {**os.environ, "TMPDIR": str(tmp), "NO_COLOR": "1"}


def start(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "marlspec", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(tmp_path),
    )


def run(tmp_path: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marlspec", *args],
        capture_output=True,
        text=True,
        env=cli_env(tmp_path),
        timeout=timeout,
        check=False,
    )


def wait_for(condition: Callable[[], bool], bound: float = 30.0) -> None:
    deadline = time.monotonic() + bound
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {bound} s")
        time.sleep(0.02)


def noted(tmp_path: Path) -> list[int]:
    path = tmp_path / "pids"
    if not path.exists():
        return []
    return [int(line) for line in path.read_text().split()]


def exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie not yet reaped by init is dead too
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (OSError, IndexError):
        return False


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return any(exists(pid) for pid in _members(pgid))


def _members(pgid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(") ", 1)[1].split()[2]) == pgid:
                out.append(int(entry))
    return out


def assert_all_gone(pids: list[int]) -> None:
    try:
        wait_for(lambda: not any(exists(p) for p in pids), bound=5)
    finally:
        for pid in pids:  # never leave them to the next test
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def stop_with(tmp_path: Path, signum: int, body: str, *extra: str) -> tuple[int, str, int]:
    """Start ``marlspec check`` on the env, wait until its process noted itself, send
    ``signum`` to the CLI; return the exit code, stderr and the env child's process group."""
    target = write_env(tmp_path, body)
    proc = start(tmp_path, "check", target, *extra)
    try:
        wait_for(lambda: bool(noted(tmp_path)) or proc.poll() is not None)
        assert proc.poll() is None, proc.communicate()
        pgid = os.getpgid(noted(tmp_path)[0])
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err, pgid


SLOW = """
class Env(ReferenceEnv):
    def reset(self, seed=None, options=None):
        if not PIDS.exists():
            note(os.getpid())
        return super().reset(seed, options)

    def step(self, actions):
        time.sleep(0.05)
        return super().step(actions)
"""


def test_ctrl_c_stops_the_check_with_one_line_exit_130_and_nothing_left(tmp_path):
    code, err, pgid = stop_with(tmp_path, signal.SIGINT, SLOW)
    assert code == 130, err
    assert err.strip().splitlines() == ["marlspec check: interrupted"]
    wait_for(lambda: not group_alive(pgid), bound=5)
    assert not [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("marlspec-")]


STUCK = """
class Env(ReferenceEnv):
    def step(self, actions):
        note(os.getpid())
        time.sleep(1000)  # stuck in a call, far longer than --timeout
"""


def test_sigterm_ends_a_child_stuck_in_a_call_at_once(tmp_path):
    started = time.monotonic()
    code, err, pgid = stop_with(tmp_path, signal.SIGTERM, STUCK, "--timeout", "300")
    assert code == 143, err
    assert err.strip().splitlines() == ["marlspec check: terminated (SIGTERM)"]
    assert time.monotonic() - started < 60
    wait_for(lambda: not group_alive(pgid), bound=5)
    assert not [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("marlspec-")]


FORKS = """
class Env(ReferenceEnv):
    def reset(self, seed=None, options=None):
        # one helper in the env's process group, one that moved to a group of its own
        for group in (None, 0):
            helper = subprocess.Popen(["sleep", "1000"], process_group=group)
            note(helper.pid)
        return super().reset(seed, options)
"""


def test_processes_the_env_starts_do_not_outlive_the_check(tmp_path):
    out = run(tmp_path, "check", write_env(tmp_path, FORKS), "--json", "-")
    assert out.returncode in (0, 1), out.stderr
    pids = noted(tmp_path)
    assert len(pids) >= 2
    assert_all_gone(pids)


CRASHES_WITH_A_GRANDCHILD = """
class Env(ReferenceEnv):
    def step(self, actions):
        pid = os.fork()  # the fork inherits the socket to the checker and keeps it open
        if pid == 0:
            time.sleep(1000)
            os._exit(0)
        note(pid)
        os._exit(7)
"""


def test_a_crash_with_a_grandchild_alive_is_a_crash_seen_at_once_not_a_hang(tmp_path):
    started = time.monotonic()
    out = run(
        tmp_path,
        "check",
        write_env(tmp_path, CRASHES_WITH_A_GRANDCHILD),
        "--timeout",
        "60",
        "--json",
        "-",
    )
    elapsed = time.monotonic() - started
    assert out.returncode == 1, out.stderr
    report = json.loads(out.stdout)
    assert {v["clause"] for v in report["violations"]} == {"EXC-1"}
    assert elapsed < 30
    assert_all_gone(noted(tmp_path))


FLOODS = """
class Env(ReferenceEnv):
    def reset(self, seed=None, options=None):
        chunk = b"x" * 1023 + b"\\n"
        for _ in range(50 * 1024):  # 50 MiB
            os.write(1, chunk)
        size = os.fstat(1).st_size  # a regular file grows with what was written
        print(f"flood done; captured on disk: {size} bytes", flush=True)
        return super().reset(seed, options)

    def step(self, actions):
        os._exit(5)
"""


def test_a_flooding_env_is_kept_to_a_bounded_tail_that_still_shows_its_last_line(tmp_path):
    out = run(tmp_path, "check", write_env(tmp_path, FLOODS), "--json", "-")
    assert out.returncode == 1, out.stderr
    report = json.loads(out.stdout)
    crashes = [v for v in report["violations"] if v["clause"] == "EXC-1"]
    assert crashes, report["violations"]
    message = crashes[0]["message"]
    assert "flood done; captured on disk:" in message
    on_disk = int(message.split("captured on disk: ")[1].split()[0])
    assert on_disk < 1024 * 1024


def descendants(root: int) -> dict[int, str]:
    """Every live process below ``root``, with its command line."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            parents[int(entry)] = int(stat.rsplit(") ", 1)[1].split()[1])
    found: dict[int, str] = {}
    frontier = [root]
    while frontier:
        parent = frontier.pop()
        for pid, ppid in parents.items():
            if ppid == parent and pid not in found:
                try:
                    found[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
                except OSError:
                    continue
                frontier.append(pid)
    return {pid: cmd.decode(errors="replace") for pid, cmd in found.items()}


def test_ctrl_c_during_demo_ros_stops_it_and_its_sim(tmp_path, domain):
    proc = start(tmp_path, "demo-ros", "--episodes", "1", "--csv", str(tmp_path / "age.csv"))
    try:
        below: dict[int, str] = {}

        def sim_started() -> bool:
            below.update(descendants(proc.pid))
            return any("marlspec.ros.sim" in cmd for cmd in below.values())

        wait_for(lambda: sim_started() or proc.poll() is not None, bound=60)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert lines[-1] == "marlspec demo-ros: interrupted"
    assert "Traceback" not in err
    assert_all_gone(list(below))


DAEMONIZES = """
class Env(ReferenceEnv):
    def reset(self, seed=None, options=None):
        if not PIDS.exists():  # once: a daemon's double fork, out of the child's session
            pid = os.fork()
            if pid == 0:
                os.setsid()
                if os.fork() == 0:
                    note(os.getpid())
                    time.sleep(1000)
                os._exit(0)
            os.waitpid(pid, 0)
        return super().reset(seed, options)
"""


def test_a_daemon_the_env_starts_does_not_outlive_the_check(tmp_path):
    out = run(tmp_path, "check", write_env(tmp_path, DAEMONIZES), "--json", "-")
    assert out.returncode == 0, out.stderr
    wait_for(lambda: len(noted(tmp_path)) == 1)
    (daemon,) = noted(tmp_path)
    assert_all_gone([daemon])


DAEMONIZES_THEN_CRASHES = DAEMONIZES.replace(
    "        return super().reset(seed, options)",
    "        return super().reset(seed, options)\n\n"
    "    def step(self, actions):\n        os._exit(3)",
)


def test_a_daemon_left_by_an_env_that_crashed_does_not_outlive_the_check(tmp_path):
    out = run(tmp_path, "check", write_env(tmp_path, DAEMONIZES_THEN_CRASHES), "--json", "-")
    assert out.returncode == 1, out.stderr
    assert "EXC-1" in {v["clause"] for v in json.loads(out.stdout)["violations"]}
    wait_for(lambda: len(noted(tmp_path)) == 1)
    assert_all_gone(noted(tmp_path))


DROPPED = """
import gc, signal, time
from marlspec.cli import _Stop

fired = []


def callback(phase, info):  # what Hypothesis's gc timing does: Python code inside a collection
    if phase == "start" and not fired:
        fired.append(1)
        signal.raise_signal(signal.SIGINT)  # the handler runs here, inside the callback
        fired.append(2)


with _Stop("check"):
    gc.callbacks.append(callback)
    try:
        gc.collect()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            pass
        print("not interrupted")
    except KeyboardInterrupt:
        print("interrupted")
    finally:
        gc.callbacks.remove(callback)
"""


def test_an_interrupt_python_drops_in_a_gc_callback_is_delivered_again_in_silence():
    # the CI run of 235db7c printed 'Exception ignored in: gc_callback ... KeyboardInterrupt'
    # before the one line: the handler had raised inside Hypothesis's gc callback
    out = subprocess.run(
        [sys.executable, "-c", DROPPED], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.stdout.strip() == "interrupted", out.stdout + out.stderr
    assert out.stderr == ""


EARLY_CTRL_C = """
import sys

class CtrlC:  # Ctrl-C landing while the CLI loads: raised as the import of a module starts
    def find_spec(self, name, path=None, target=None):
        if name == "marlspec.conformance.report":
            raise KeyboardInterrupt
        return None

def ctrl_c():
    raise KeyboardInterrupt

if WHILE_LOADING:
    sys.meta_path.insert(0, CtrlC())
else:  # Ctrl-C after loading, while the command looks for processes orphaned earlier
    import marlspec.cli
    marlspec.cli.adopt_orphans = ctrl_c
sys.argv = ["marlspec", "check", "reference.py:ReferenceEnv", "--json", "-"]
from marlspec.__main__ import main
sys.exit(main())
"""


@pytest.mark.parametrize("loading", [True, False], ids=["loading-the-cli", "before-the-command"])
def test_ctrl_c_before_the_command_runs_is_one_line_and_exit_130(tmp_path, loading):
    # a Ctrl-C in the first third of a second (the CLI's imports, its start) printed
    # KeyboardInterrupt's traceback and died of SIGINT
    script = EARLY_CTRL_C.replace("WHILE_LOADING", repr(loading))
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        check=False,
    )
    assert (out.returncode, out.stdout) == (130, ""), out.stderr
    assert out.stderr.splitlines() == ["marlspec: interrupted"]


EARLY_SIGTERM = """
import os
import signal
import sys

def sigterm(*_):
    os.kill(os.getpid(), signal.SIGTERM)

class Term:  # SIGTERM landing while the CLI loads
    def find_spec(self, name, path=None, target=None):
        if name == "marlspec.conformance.report":
            sigterm()
        return None

if WHILE_LOADING:
    sys.meta_path.insert(0, Term())
else:  # after loading, while the command looks for processes orphaned earlier
    import marlspec.cli
    marlspec.cli.adopt_orphans = sigterm
sys.argv = ["marlspec", "check", "reference.py:ReferenceEnv", "--json", "r.json"]
from marlspec.__main__ import main
sys.exit(main())
"""


@pytest.mark.parametrize("loading", [True, False], ids=["loading-the-cli", "before-the-command"])
def test_sigterm_before_the_command_runs_is_one_line_and_exit_143(tmp_path, loading):
    # it was the default action: the process died by the signal without a word, and a report
    # of an earlier run stayed
    (tmp_path / "r.json").write_text('{"verdict": "pass"}', encoding="utf-8")
    script = EARLY_SIGTERM.replace("WHILE_LOADING", repr(loading))
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        check=False,
    )
    assert (out.returncode, out.stdout) == (143, ""), out.stderr
    assert out.stderr.splitlines() == ["marlspec: terminated (SIGTERM)"]
    assert (tmp_path / "r.json").exists() is loading  # parsed: the stale report is cleared
