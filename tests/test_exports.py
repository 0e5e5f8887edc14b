"""``__all__`` is the public API: sorted, importable, each name exported by one subpackage."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import pytest

import marlspec

SUBPACKAGES = ["agents", "checks", "conformance", "contracts", "envs", "spec", "trainer", "traces"]


def test_the_top_level_all_is_sorted_unique_and_importable():
    names = marlspec.__all__
    isort_style = sorted(names, key=lambda n: (0 if n.isupper() else 1 if n[0].isupper() else 2, n))
    assert names == isort_style
    assert len(names) == len(set(names))
    for name in names:
        assert hasattr(marlspec, name), name


def test_every_public_name_is_exported_by_exactly_one_subpackage():
    owner = {}
    for sub in SUBPACKAGES:
        module = importlib.import_module(f"marlspec.{sub}")
        for name in module.__all__:
            obj = getattr(module, name)
            assert name not in owner or owner[name][1] is obj, (name, owner[name][0], sub)
            owner.setdefault(name, (sub, obj))
    for name in marlspec.__all__:
        if name in owner:
            assert getattr(marlspec, name) is owner[name][1], name


def test_every_module_declares_all_and_its_names_exist():
    for info in pkgutil.walk_packages(marlspec.__path__, "marlspec."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        assert hasattr(module, "__all__"), info.name
        for name in module.__all__:
            assert hasattr(module, name), (info.name, name)


def test_import_marlspec_needs_no_optional_dependency():
    code = (
        "import sys\n"
        "for m in ('rclpy', 'rosbags', 'torch'): sys.modules[m] = None\n"
        "import marlspec, marlspec.cli\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


QMIX_PARTS = ["qmix_buffer", "qmix_config", "qmix_errors", "qmix_learner", "qmix_nets"]


def test_qmix_is_one_public_module_whose_names_come_from_one_part_each():
    pytest.importorskip("torch")
    qmix = importlib.import_module("marlspec.agents.qmix")
    names = qmix.__all__
    assert names == sorted(
        names, key=lambda n: (0 if n.isupper() else 1 if n[0].isupper() else 2, n)
    )
    owner = {}
    for part in QMIX_PARTS:
        module = importlib.import_module(f"marlspec.agents.{part}")
        for name in module.__all__:
            assert name not in owner, (name, owner.get(name), part)
            owner[name] = part
            if name in names:
                assert getattr(qmix, name) is getattr(module, name), name


def test_import_marlspec_agents_does_not_import_torch():
    code = "import sys, marlspec.agents\nprint('torch' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_every_module_imports_first_with_nothing_of_marlspec_loaded():
    # an import cycle shows only when its modules load in one order: marlspec.envs imported
    # first (a user's `from marlspec.envs.references import ...`) went envs -> checks ->
    # trainer -> envs once `import marlspec` stopped loading the trainer first
    code = (
        "import importlib, pkgutil, sys\n"
        "import marlspec\n"
        "names = [i.name for i in pkgutil.walk_packages(marlspec.__path__, 'marlspec.')\n"
        "         if not i.name.endswith('__main__')]\n"
        "for name in names:\n"
        "    for loaded in [m for m in sys.modules if m.split('.')[0] == 'marlspec']:\n"
        "        del sys.modules[loaded]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as err:\n"
        "        print(name, type(err).__name__, err)\n"
        "print(len(names))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    *failed, count = out.stdout.splitlines()
    assert failed == []
    assert int(count) > 100
