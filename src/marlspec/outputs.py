"""The files and streams a command writes its results to, and what it may not leave behind.

Every output option a command line names (:data:`OUTPUTS`) is checked before any work starts
(:func:`output_problem`: a folder that exists, not a directory, no trailing separator;
:func:`output_clash`: two outputs on one file, an output over an input), written with one line
and exit 2 when the write fails at the end (:func:`write_output`, :func:`write_stdout`), and
cleared when the command cannot give its own verdict (:func:`no_stale_reports`), found even on
a command line that did not parse (:func:`scan_outputs`). The exit codes are :class:`ExitCode`.
What a command tells a person goes to stderr best-effort (:data:`HUMAN_STDERR`, :func:`say`): a
broken stderr loses those lines, never the exit code the verdict gives.
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import errno
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from marlspec.errors import LoadError

__all__ = [
    "HUMAN_STDERR",
    "OUTPUTS",
    "ExitCode",
    "HumanStderr",
    "inputs_of",
    "no_stale_reports",
    "output_clash",
    "output_problem",
    "printable",
    "refused_outputs",
    "repeated_output",
    "say",
    "scan_outputs",
    "write_output",
    "write_stdout",
]


class ExitCode(enum.IntEnum):
    """Process exit codes of every marlspec command."""

    OK = 0
    VIOLATIONS = 1
    USAGE = 2
    INTERNAL = 3


def write_output(path: str, text: str, option: str = "--json") -> None:
    """Write an output file the command line names (its folder was checked to exist before any
    work started).

    Raises:
        LoadError: it cannot be written (a full disk, a device that refuses it): one line
            naming the option and the path; the command exits 2 and leaves no stale report.
    """
    try:
        with open(path, "w", encoding="utf-8") as file:
            file.write(text)
    except OSError as err:
        raise LoadError(f"cannot write {option} {path}: {err.strerror or err}") from None


def write_stdout(text: str, what: str = "the JSON report") -> None:
    """Write ``what`` to stdout, and flush it (a ``--json -`` report, a command's result).

    Raises:
        LoadError: stdout is closed (``>&-``) or refuses it (a full disk, ``>/dev/full``): one
            line; the command exits 2. Whatever stayed in stdout's buffer is dropped, so the
            interpreter's own flush at exit does not fail a second time.
    """
    stream = sys.stdout
    try:
        if stream is None:  # started with fd 1 closed
            raise OSError(errno.EBADF, "stdout is closed")
        stream.write(text)
        stream.flush()
    except (OSError, ValueError) as err:  # ValueError: a closed stream
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        if stream is not None:
            _drop(stream)
        raise LoadError(f"cannot write {what} to stdout: {reason}") from None


def _drop(stream: Any) -> None:
    """Point ``stream``'s file descriptor at ``/dev/null``: what it still buffers goes nowhere."""
    with contextlib.suppress(Exception):
        fd = stream.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)


class HumanStderr:
    """``sys.stderr`` (looked up at each call), for what a command tells a person: rich's
    consoles (:func:`~marlspec.conformance.render.stderr_console`) and the one-line messages
    (:func:`say`). A write or flush that fails (a pipe whose reader is gone, ``2>/dev/full``) is
    dropped: stderr's descriptor is pointed at ``/dev/null``, with what it still buffers (so the
    interpreter's own flush at exit does not fail: exit 120), and later lines go nowhere; a
    closed stream (``2>&-``) takes nothing. Human output is
    best-effort: when it is printed the verdict was reached and the machine reports written (or
    cleared), so a broken stderr changes no exit code (docs/ci.md)."""

    @staticmethod
    def _stream() -> Any:
        stream = sys.stderr
        return getattr(stream, "rich_proxied_file", stream)  # under a rich Progress: stderr

    def write(self, text: str) -> int:
        stream = self._stream()
        try:
            if stream is not None:
                stream.write(text)
        except OSError:
            _drop(stream)
        except ValueError:  # a closed stream (nothing to drop), or one that cannot encode it
            pass
        return len(text)

    def flush(self) -> None:
        stream = self._stream()
        try:
            if stream is not None:
                stream.flush()
        except OSError:
            _drop(stream)
        except ValueError:
            pass

    def isatty(self) -> bool:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            return bool(self._stream().isatty())
        return False

    def fileno(self) -> int:
        stream = self._stream()
        if stream is None:
            raise OSError(errno.EBADF, "stderr is closed")
        return int(stream.fileno())

    @property
    def encoding(self) -> str:
        return str(getattr(self._stream(), "encoding", None) or "utf-8")


HUMAN_STDERR = HumanStderr()
"""The one best-effort stderr every human output writes through."""


def printable(text: str) -> str:
    """``text`` with each character that is not printable written as ``repr`` writes it
    (``\\x1b``, ``\\x00``, ``\\n``, ``\\u2028``, a lone surrogate ``\\udcff``): one line
    that cannot drive the terminal it is shown on (an exception's NUL or ``ESC[31m``)."""
    if text.isprintable():
        return text
    return "".join(
        c if c.isprintable() else c.encode("unicode_escape", "backslashreplace").decode("ascii")
        for c in text
    )


def say(line: str) -> None:
    """Print ``line`` on stderr as one :func:`printable` line, best-effort (:class:`HumanStderr`):
    a command's error lines come after its reports were written or cleared."""
    HUMAN_STDERR.write(printable(line) + "\n")
    HUMAN_STDERR.flush()


def no_stale_reports(
    args: argparse.Namespace,
    message: str,
    error_type: str = "LoadError",
    case: str = "load",
    inputs: list[str] | None = None,
) -> None:
    """No report file may still say what an earlier run found once this one cannot give its
    own verdict (exit 2, 3 or ``128 + N``): the JSON report file is removed and the JUnit file
    holds one test case in error. Also run as a command starts (:func:`main`), so a run that is
    killed outright leaves the same, and the verdict, when it comes, replaces it.

    A file that is one of the command's ``inputs`` (default: the parsed ones) is left alone; a
    JUnit path that another output names too is removed, not given the placeholder (the other
    option expected something else there). A path given with a trailing separator
    (``r.json/``) names the file without it, where an earlier version wrote."""
    json_path = _unslashed(getattr(args, "json", None))
    junit_path = _unslashed(getattr(args, "junit", None))
    inputs = _input_paths(args) if inputs is None else inputs
    if json_path and json_path != "-" and not _is_input(json_path, inputs):
        with contextlib.suppress(OSError):  # each on its own: one that fails stops no other
            _clear(json_path)
    if junit_path and junit_path != "-" and not _is_input(junit_path, inputs):
        others = [_unslashed(p) for o, p in _named_outputs(args) if o != "--junit"]
        if any(_same_file(junit_path, p) for p in others if p and p != "-"):
            with contextlib.suppress(OSError):
                _clear(junit_path)
        elif _plain_file(junit_path):
            from marlspec.conformance.junit import load_error_junit

            target = next(
                (str(v) for k in ("target", "agent", "file") if (v := getattr(args, k, None))),
                "",
            )
            text = load_error_junit(target, message, error_type=error_type, case=case)
            try:
                Path(junit_path).write_text(text, encoding="utf-8")
            except OSError:  # a file this user cannot write (another's, in a shared folder)
                with contextlib.suppress(OSError):
                    os.unlink(junit_path)  # gone, then: it claims nothing


def _unslashed(path: str | None) -> str | None:
    """``path`` without trailing separators (``None`` for nothing left, or nothing given)."""
    if not isinstance(path, str):
        return None
    stripped = path.rstrip(os.sep + (os.altsep or ""))
    return stripped or (path if path in ("", "-") else None)


def _plain_file(path: str) -> bool:
    """Whether ``path`` is a regular file (through a symlink) or nothing yet: a report
    placeholder may go there. A device (``/dev/null``), a pipe or a socket keeps nothing stale."""
    return not os.path.lexists(path) or os.path.isfile(path)


def _clear(path: str) -> None:
    """Leave no earlier report at ``path``: a regular file is removed, the regular file a
    symlink points to is emptied (the link stays), a device, pipe or socket is left alone (as
    root, removing ``/dev/null`` and writing a file in its place would break the machine)."""
    if os.path.islink(path):
        if os.path.isfile(path):
            with open(path, "w", encoding="utf-8"):
                pass
        return
    if os.path.isfile(path):
        os.unlink(path)


OUTPUTS = ("json", "junit", "save_repro", "trace", "csv", "output", "dump")
"""The options that name a file the command writes."""

_TO_STDOUT = frozenset({"json", "output"})
"""The outputs for which ``-`` means stdout; for the others it is refused."""
_READ_BACK = {"--trace": "demo checks the trace it wrote by reading it back"}
"""Outputs the command reads again: a device or pipe keeps nothing to read (`demo --trace
/dev/null` failed a correct demo with EV-3, "no events")."""


def _named_outputs(args: argparse.Namespace) -> list[tuple[str, str]]:
    """``(--option, path)`` for every output the command line gives (``-`` and ``""`` too)."""
    return [
        (f"--{key.replace('_', '-')}", path)
        for key in OUTPUTS
        if isinstance(path := getattr(args, key, None), str)
    ]


def refused_outputs(
    parser: argparse.ArgumentParser, words: Sequence[str], args: argparse.Namespace
) -> bool:
    """Whether the outputs of a command line that parsed cannot be written as given (an
    option given twice, :func:`output_clash`, :func:`output_problem`): then the one line is
    printed (after the reports are cleared) and no report file names an earlier run's verdict
    (the earlier path of an option given twice included)."""
    repeated = repeated_output(parser, words)
    problem = repeated[0] if repeated else output_clash(args) or output_problem(args)
    if problem is None:
        return False
    no_stale_reports(args, problem)
    for earlier in repeated[1] if repeated else ():
        no_stale_reports(earlier, problem, inputs=_input_paths(args))
    say(f"marlspec {args.command}: {problem}")
    return True


def output_clash(args: argparse.Namespace) -> str | None:
    """Why the command's output files cannot be written as given (two options naming one
    file, or an output that is one of its inputs: the report would overwrite the env's
    source, a replay's dump the bag or the mapping), or ``None``."""
    named = [(option, path) for option, path in _named_outputs(args) if path not in ("-", "")]
    inputs = _input_paths(args)
    for index, (option, path) in enumerate(named):
        if _is_input(path, inputs):
            return f"{option} {path} is an input of this command: it would be overwritten"
        for other, other_path in named[:index]:
            if _same_file(path, other_path):
                return f"{other} and {option} name the same file ({path}): give each its own"
    return None


def output_problem(args: argparse.Namespace) -> str | None:
    """Why an output the command line names cannot be written (checked before any work, for
    every output option of every command: the work would be lost at the end), or ``None``."""
    for option, path in _named_outputs(args):
        if path == "-":
            if option.removeprefix("--").replace("-", "_") in _TO_STDOUT:
                continue
            return f"{option} -: '-' (stdout) is not a file here"
        if not path:
            return f"{option}: an empty path"
        if path.endswith(os.sep) or (os.altsep and path.endswith(os.altsep)):
            return f"{option} {path}: ends in a separator (that is a folder, not a file)"
        if os.path.isdir(path):
            return f"{option} {path}: is a directory"
        if option in _READ_BACK and os.path.exists(path) and not os.path.isfile(path):
            return f"{option} {path}: not a regular file ({_READ_BACK[option]})"
        folder = os.path.dirname(path) or os.curdir
        if not os.path.isdir(folder):
            why = "is not a directory" if os.path.lexists(folder) else "does not exist"
            if os.path.islink(folder) and not os.path.exists(folder):
                why = f"is a link to {os.readlink(folder)!r}, which does not exist"
            return f"{option} {path}: the folder {folder} {why}"
        if os.path.islink(path) and not os.path.exists(path):  # a dangling link: its target
            where = os.path.dirname(os.path.realpath(path))  # is what would be written
            if not os.path.isdir(where):
                target = os.readlink(path)
                return f"{option} {path}: a link to {target!r}, whose folder does not exist"
        if not os.access(path if os.path.exists(path) else folder, os.W_OK):
            return f"{option} {path}: permission denied"
    return None


def _same_file(path: str, other: str) -> bool:
    same = os.path.abspath(path) == os.path.abspath(other)
    with contextlib.suppress(OSError, ValueError):
        same = same or os.path.samefile(path, other)
    return same


def _input_paths(args: argparse.Namespace) -> list[str]:
    """The files the command reads (a file target's path before its ``:NAME``; a bag's files)."""
    words: list[str] = []
    for key, value in vars(args).items():
        if key in OUTPUTS or key == "command":
            continue
        if isinstance(value, str):
            words.append(value)
        elif isinstance(value, list):
            words += [v for v in value if isinstance(v, str)]
    return inputs_of(words)


def inputs_of(words: list[str]) -> list[str]:
    """The paths ``words`` may name: each, the part before a ``:NAME``, and for a folder (a
    rosbag2 bag) its metadata and storage files; for a file, an sqlite3 bag's side files; for a
    ``module:NAME`` target, the files that module would be imported from."""
    found: list[str] = []
    for word in words:
        if ":" in word:
            found += _module_files(word.rpartition(":")[0])
        for path in (word, word.rpartition(":")[0]) if ":" in word else (word,):
            if not path:
                continue
            found.append(path)
            if os.path.isdir(path):
                with contextlib.suppress(OSError):
                    found += [
                        os.path.join(path, name)
                        for name in os.listdir(path)
                        if name == "metadata.yaml" or ".mcap" in name or ".db3" in name
                    ]
            else:
                found += [path + side for side in ("-wal", "-shm", "-journal")]
    return found


def _module_files(module: str) -> list[str]:
    """The files ``module`` (``pkg.mod``) could be imported from, found on ``sys.path`` without
    importing anything (no user code runs in the checking process): ``pkg/mod.py`` and
    ``pkg/mod/__init__.py`` under each entry. A ``--json myenv.py`` for the target
    ``myenv:Env`` removed the target's source before the child imported it."""
    parts = module.split(".")
    if not all(part.isidentifier() for part in parts):
        return []
    found: list[str] = []
    for entry in sys.path:
        base = os.path.join(entry or os.curdir, *parts)
        found += [base + ".py", os.path.join(base, "__init__.py")]
    return found


def _is_input(path: str, inputs: list[str]) -> bool:
    """Whether ``path`` is one of the command's inputs (never removed or overwritten before it
    is read: the run's own report refuses it, or overwrites it, as before)."""
    for other in inputs:
        with contextlib.suppress(OSError, ValueError):
            if os.path.samefile(path, other):
                return True
    return False


def scan_outputs(
    parser: argparse.ArgumentParser, words: Sequence[str]
) -> tuple[argparse.Namespace, list[str]]:
    """The outputs a command line that did not parse names, and its other words (each a
    possible input): found leniently, the way argparse would have (``--json PATH``,
    ``--json=PATH``, an unambiguous prefix ``--jso PATH``, ``-oPATH``), in the subcommand
    the words reach (in every subcommand, for one that is not known: ``chek --json r.json``)."""
    named, others = _output_words(parser, words)
    return argparse.Namespace(**{dest: path for dest, _, path in named}), others


def repeated_output(
    parser: argparse.ArgumentParser, words: Sequence[str]
) -> tuple[str, list[argparse.Namespace]] | None:
    """Why a command line that parsed names one output twice (``--json a.json --json
    b.json``: argparse keeps the last, and ``a.json`` would go on saying what an earlier run
    found), and the earlier paths, one namespace each, to clear; or ``None``."""
    named, _ = _output_words(parser, words)
    last = {dest: (option, path) for dest, option, path in named}
    earlier = [(dest, path) for dest, _, path in named if last[dest][1] != path]
    if not earlier:
        return None
    dest, path = earlier[0]
    option, kept = last[dest]
    message = f"{option} is given twice ({path}, then {kept}): give it once"
    return message, [argparse.Namespace(**{d: p}) for d, p in earlier]


def _output_words(
    parser: argparse.ArgumentParser, words: Sequence[str]
) -> tuple[list[tuple[str, str, str]], list[str]]:
    """``(dest, option, path)`` of each output ``words`` name, in order, and the other words."""
    named: list[tuple[str, str, str]] = []
    others: list[str] = []
    current = [parser]
    index = 0
    while index < len(words):
        word = words[index]
        index += 1
        if word == "--":
            others += words[index:]
            break
        if word.startswith("-") and word != "-":
            if word.startswith("--"):
                name, equals, value = word.partition("=")
            else:
                name, value = word[:2], word[2:]
                equals = "=" if value else ""
            action = next(filter(None, (_option(p, name) for p in current)), None)
            if action is not None and action.dest in OUTPUTS:
                if not equals:
                    if index >= len(words):
                        continue
                    value, index = words[index], index + 1
                named.append((action.dest, f"--{action.dest.replace('_', '-')}", value))
                continue
        others.append(word)
        if len(current) == 1 and (sub := _subcommands(current[0])):
            current = [sub[word]] if word in sub else _every_command(current[0])
    return named, others


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommands of ``parser`` by name (none: empty)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _every_command(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every subcommand below ``parser``, nested ones included (``bag info``)."""
    found: list[argparse.ArgumentParser] = []
    for sub in _subcommands(parser).values():
        found += [sub, *_every_command(sub)]
    return found


def _option(parser: argparse.ArgumentParser, name: str) -> argparse.Action | None:
    """The option ``name`` (or the one option it is a prefix of) of ``parser``."""
    actions = parser._option_string_actions
    if name in actions:
        return actions[name]
    if name.startswith("--") and parser.allow_abbrev:
        matches = {id(a): a for text, a in actions.items() if text.startswith(name)}
        if len(matches) == 1:
            return next(iter(matches.values()))
    return None
