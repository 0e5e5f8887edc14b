"""gate_demo: a tiny third-party project whose env and agents are gated by marlspec in CI."""
