"""Report paths a careless CI script gives: the report never overwrites an input or another
report, and a link, pipe or device is written through, never replaced.

A red team found, as root (the usual CI container): ``--json`` naming a device or a symlink
removed it at the start of the command and left a regular file in its place (``/dev/null``
would have gone); ``--json X --junit X`` left JSON where a JUnit publisher looked for XML;
``--json victim.py`` for the target ``victim.py:ReferenceEnv`` overwrote the env's source with
the report, exit 0.
"""

from __future__ import annotations

import json
import os
import shutil
import threading
from pathlib import Path

import pytest
from cli_run import marlspec

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "conformance" / "envs" / "reference.py"


@pytest.fixture
def victim(tmp_path: Path) -> Path:
    path = tmp_path / "victim.py"
    shutil.copy(REFERENCE, path)
    return path


def test_a_report_over_the_targets_own_file_is_refused(victim: Path, tmp_path: Path):
    before = victim.read_bytes()
    out = marlspec("check", f"{victim}:ReferenceEnv", "--json", str(victim), cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "is an input of this command" in out.stderr
    assert victim.read_bytes() == before


@pytest.mark.parametrize(("first", "second"), [("--json", "--junit"), ("--json", "--save-repro")])
def test_two_outputs_naming_one_file_are_refused(victim: Path, tmp_path: Path, first, second):
    out = marlspec(
        "check", f"{victim}:ReferenceEnv", first, "r.out", second, "./r.out", cwd=tmp_path
    )
    assert out.returncode == 2, out.stderr
    assert "name the same file" in out.stderr
    assert not (tmp_path / "r.out").exists()


def test_a_mapping_written_over_its_own_bag_is_refused(tmp_path: Path):
    bag = tmp_path / "run.mcap"
    bag.write_bytes(b"not read: refused before")
    out = marlspec("bag", "mapping", str(bag), "-o", str(bag), cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "--output" in out.stderr
    assert "is an input of this command" in out.stderr
    assert bag.read_bytes() == b"not read: refused before"


def test_a_report_through_a_symlink_keeps_the_link(victim: Path, tmp_path: Path):
    real = tmp_path / "reports" / "real.json"
    real.parent.mkdir()
    real.write_text('{"verdict": "pass", "stale": true}', encoding="utf-8")
    link = tmp_path / "latest.json"
    link.symlink_to(real)
    out = marlspec("check", f"{victim}:ReferenceEnv", "--json", str(link), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert link.is_symlink()
    report = json.loads(real.read_text(encoding="utf-8"))
    assert report["verdict"] == "pass"
    assert "stale" not in report


def test_a_report_into_a_pipe_is_read_by_its_reader(victim: Path, tmp_path: Path):
    # what `--json >(jq .)` hands the command: a pipe, kept and written through
    fifo = tmp_path / "report.pipe"
    os.mkfifo(fifo)
    got: list[str] = []

    def read() -> None:
        with open(fifo, encoding="utf-8") as pipe:
            got.append(pipe.read())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    out = marlspec("check", f"{victim}:ReferenceEnv", "--json", str(fifo), cwd=tmp_path)
    reader.join(timeout=30)
    assert out.returncode == 0, out.stderr
    assert fifo.is_fifo()
    assert got
    assert json.loads(got[0])["verdict"] == "pass"


def test_a_device_is_written_through_not_replaced(victim: Path, tmp_path: Path):
    device = tmp_path / "null"
    try:
        os.mknod(device, 0o666 | 0o020000, os.makedev(1, 3))  # a character device: /dev/null's
    except PermissionError:
        pytest.skip("making a device needs root (what the red team ran as)")
    out = marlspec(
        "check", f"{victim}:ReferenceEnv", "--json", str(device), "--junit", "r.xml", cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    assert device.is_char_device()
    assert (tmp_path / "r.xml").read_text(encoding="utf-8").startswith("<?xml")
