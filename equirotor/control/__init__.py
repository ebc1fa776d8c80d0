"""Classical controllers and the controller interface shared with learned policies.

Controllers are looked up by name with :func:`get_controller` ("geometric", "geometric-decoupled");
anything implementing :class:`Controller` can be flown by :func:`equirotor.evaluation.fly`.
"""
from .base import Controller, controller_names, get_controller, register_controller
from .geometric import VARIANTS, GeometricController, GeometricGains

__all__ = [
    "Controller", "controller_names", "get_controller", "register_controller",
    "GeometricController", "GeometricGains", "VARIANTS",
]
