"""Symmetry groups of the quadrotor frameworks and how they act on observations and actions."""
from .groups import GROUPS, act, discrete_generators, lie_generators, random_elements, rho, rot_e3

__all__ = ["GROUPS", "act", "discrete_generators", "lie_generators", "random_elements", "rho", "rot_e3"]
