"""The merge gate: marlspec certifies the project's env and agents (fixtures from its plugin)."""


def test_the_env_conforms(marlspec_check_env):
    marlspec_check_env("gate_demo.envs:make_env")


def test_the_agent_conforms(marlspec_check_agent):
    marlspec_check_agent("gate_demo.agents:make_good_agent", env="gate_demo.envs:make_env")


def test_the_planted_bad_agent_conforms(marlspec_check_agent):
    # The planted bug (see README.md): this test fails on purpose and names clause AG-1.
    marlspec_check_agent("gate_demo.agents:make_bad_agent", env="gate_demo.envs:make_env")
