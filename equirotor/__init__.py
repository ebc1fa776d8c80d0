"""equirotor: equivariant reinforcement learning for quadrotor low-level control.

Layers (data flows one way, top depends on bottom):
    dynamics -> tasks -> envs -> symmetry/nets -> algos -> evaluation -> export -> cli

Importing the package has no side effects beyond registering the Gymnasium environments
(lazily, on first import of :mod:`equirotor.envs`).
"""

__version__ = "0.1.0"
