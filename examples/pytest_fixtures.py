"""The marlspec pytest fixtures gate a project's env and agent (run it: python pytest_fixtures.py).

The tests below are those of ``examples/ci_gate/tests/test_gate.py``, on that example project.
"""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "ci_gate" / "src"))  # as pip install -e


def test_the_env_conforms(marlspec_check_env):
    marlspec_check_env("gate_demo.envs:make_env")


def test_the_agent_conforms(marlspec_check_agent):
    marlspec_check_agent("gate_demo.agents:make_good_agent", env="gate_demo.envs:make_env")


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q", "-p", "no:cacheprovider"]))
