"""Classical controllers and the controller interface shared with learned policies.

Controllers are looked up by name with :func:`get_controller` ("geometric", "geometric-decoupled");
anything implementing :class:`Controller` can be flown by :func:`equirotor.evaluation.fly`.
:class:`FeedForward` wraps any of them (or a learned policy) with the reference feed-forward of
definitions §9.
"""
from .base import Controller, controller_names, get_controller, register_controller
from .feedforward import FeedForward, reference_frame
from .geometric import VARIANTS, GeometricController, GeometricGains

__all__ = [
    "Controller", "controller_names", "get_controller", "register_controller",
    "GeometricController", "GeometricGains", "VARIANTS", "FeedForward", "reference_frame",
]
