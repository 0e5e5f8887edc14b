"""The locks (``requirements/dev.lock``, ``requirements/torch.lock``) pin what pyproject asks
for, and the venv holds them.

``make setup`` installs both with ``--require-hashes --no-deps``; these tests catch a lock
that no longer satisfies pyproject (a range changed without ``make lock``) and a venv that drifted
from the lock (installed by hand, or by an older set-up).
"""

from __future__ import annotations

import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
LOCKS = (ROOT / "requirements" / "dev.lock", ROOT / "requirements" / "torch.lock")
EXTRAS = ("dev", "ros", "bag", "plot", "torch")  # the Makefile's EXTRAS, and the torch lock
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?$")


def locked() -> dict[str, list[tuple[Version, Marker | None]]]:
    """Every pin of the lock: name -> [(version, marker)] (a universal lock may fork a name)."""
    pins: dict[str, list[tuple[Version, Marker | None]]] = {}
    for lock in LOCKS:
        for line in lock.read_text("utf-8").splitlines():
            match = PIN.match(line)
            if match:
                name, version, marker = match.groups()
                pin = (Version(version), Marker(marker) if marker else None)
                forks = pins.setdefault(canonicalize_name(name), [])
                if pin not in forks:
                    forks.append(pin)
    return pins


def applies(marker: Marker | None) -> bool:
    return marker is None or marker.evaluate()


def wanted() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))
    extras = project["project"]["optional-dependencies"]
    texts = [*project["project"]["dependencies"], *project["build-system"]["requires"]]
    for extra in EXTRAS:
        texts += extras[extra]
    for extra_in in ("build.in", "torch.in"):
        texts += [r.strip() for r in (ROOT / "requirements" / extra_in).read_text().splitlines()]
    return [Requirement(t) for t in texts if t and not t.startswith("#")]


@pytest.mark.parametrize("lock", LOCKS, ids=lambda p: p.name)
def test_every_line_of_a_lock_that_names_a_package_is_an_exact_pin_with_hashes(lock):
    text = lock.read_text("utf-8")
    blocks = [b for b in re.split(r"\n(?=[A-Za-z0-9])", text) if b[:1].isalnum()]
    assert len(blocks) > 5
    for block in blocks:
        assert PIN.match(block.splitlines()[0]), block.splitlines()[0]
        assert "--hash=sha256:" in block, block.splitlines()[0]


def test_the_lock_satisfies_every_requirement_of_pyproject_and_its_locked_extras():
    pins = locked()
    for req in wanted():
        if req.marker is not None and not req.marker.evaluate():
            continue
        versions = [v for v, m in pins.get(canonicalize_name(req.name), []) if applies(m)]
        assert versions, f"{req.name} is in no lock: run 'make lock'"
        assert all(req.specifier.contains(v, prereleases=True) for v in versions), (
            f"the lock pins {req.name} {versions}, pyproject wants {req}: run 'make lock'"
        )


@pytest.mark.skipif(
    not sys.prefix.startswith(str(ROOT)), reason="runs only in the project's own .venv"
)
def test_the_venv_holds_exactly_the_locked_versions():
    drift = []
    for name, forks in locked().items():
        for version, marker in forks:
            if not applies(marker):
                continue
            try:
                installed = Version(metadata.version(name))
            except metadata.PackageNotFoundError:
                drift.append(f"{name}: not installed (locked {version})")
                continue
            if installed != version:
                drift.append(f"{name}: {installed} installed, {version} locked")
    assert not drift, "the venv drifted from the lock (rm -rf .venv; make setup): " + "; ".join(
        drift
    )
