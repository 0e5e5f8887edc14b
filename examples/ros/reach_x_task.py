"""A user task for the ROS 2 connector (docs/ros2.md, "Your own task").

Name it in a connector configuration, ``task = "examples/ros/reach_x_task.py:ReachX"``, or pass
``ReachX(agents)`` as ``Ros2ParallelEnv(config, task=...)``.
"""

import numpy as np
from gymnasium import spaces
from marlspec.ros import TaskResult


class ReachX:
    def __init__(self, agents):
        self.agents = agents
        self.obs, self.act = spaces.Box(-10, 10, (3,), np.float32), spaces.Discrete(2)

    def observation_space(self, agent):   # asked once per agent
        return self.obs

    def action_space(self, agent):
        return self.act

    def command(self, agent, action):     # (linear m/s, angular rad/s); ValueError: invalid
        return (0.1 * int(action), 0.0)

    def reset(self, seed, samples):       # every robot's reset Sample (commit, x, y, ..., extras)
        return {a: self.observe(samples[a]) for a in self.agents}

    def observe(self, s):
        return np.array([s.x, s.y, s.extras[0] if s.extras else 0.0], np.float32)

    def step(self, step):                 # a TaskStep
        done = step.step_index >= 99
        return TaskResult(
            {a: self.observe(step.samples[a]) for a in step.active},
            {a: -abs(step.samples[a].x) for a in step.active},
            dict.fromkeys(step.active, done),
            dict.fromkeys(step.active, False),
        )
