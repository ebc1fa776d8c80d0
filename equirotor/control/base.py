"""The controller interface shared by classical controllers and learned policies, and the registry
that looks controllers up by name.

A controller maps the true state of N vehicles and their reference to a commanded wrench:

    f, M = controller(state, ref, dt)      # f (N,) [N], M (N, 3) [N m] body frame, before saturation

It may keep internal state (integral terms, observation history, recurrent memory); ``reset(n, rng)``
clears it for a fresh flight of n vehicles. ``rng`` (a numpy Generator) is there for stochastic
controllers (e.g. a policy sampling its actions); deterministic controllers ignore it.
"""
from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..dynamics import QuadParams, QuadState
from ..tasks import Reference

__all__ = ["Controller", "register_controller", "get_controller", "controller_names"]


@runtime_checkable
class Controller(Protocol):
    """Anything :func:`equirotor.evaluation.fly` can fly."""

    name: str

    def __call__(self, state: QuadState, ref: Reference, dt: float) -> tuple[np.ndarray, np.ndarray]:
        ...

    def reset(self, n: int, rng: np.random.Generator | None = None) -> None:
        ...


_REGISTRY: dict[str, Callable[..., Controller]] = {}


def register_controller(name: str, factory: Callable[..., Controller]) -> None:
    """Make ``factory(params: QuadParams, **kwargs) -> Controller`` available as ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"controller name must be a non-empty string, got {name!r}")
    _REGISTRY[name] = factory


def controller_names() -> list[str]:
    return sorted(_REGISTRY)


def get_controller(name: str | Controller, params: QuadParams | None = None, **kwargs) -> Controller:
    """Controller by name (see :func:`controller_names`) for vehicles with ``params`` (default nominal).

    A controller object is returned unchanged. Keyword arguments go to the controller's constructor.
    """
    if not isinstance(name, str):
        if callable(name):
            return name
        raise ValueError(f"controller must be a registered name or a callable controller, got {name!r}")
    if name not in _REGISTRY:
        raise ValueError(f"unknown controller {name!r}; choose one of {controller_names()}")
    return _REGISTRY[name](QuadParams() if params is None else params, **kwargs)
