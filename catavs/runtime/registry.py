"""What the launcher and the deployment need to know of the services, handed to them by the caller.

The services live above the runtime (:mod:`catavs.services` imports :mod:`catavs.runtime`, never
the reverse): the launcher checks a launch file's parameters, the deployment asks each placed
service its topics, through a :class:`ServiceRegistry` the CLI (or a test) passes in, which
:data:`catavs.services.REGISTRY` implements. The service kinds themselves are the launcher's
vocabulary (:data:`catavs.runtime.launch.SERVICE_KINDS`: which it starts, in which order it stops them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pydantic import BaseModel

__all__ = ["ServiceRegistry"]


@dataclass(frozen=True)
class ServiceRegistry:
    """The services' entry points the runtime calls.

    ``parse_params(kind, params) -> BaseModel``: the validated parameters of a service kind
    (CatavsError naming the bad field); ``make_service(kind, params, name=None, scenario=None)``:
    the service object (its ``outputs`` and ``inputs`` name its topics; ``scenario``, a constructed
    scenario, replaces the one ``params`` would name); ``driver_ros_keys(scenario,
    ros2_params) -> list[str]``: the Zenoh keys of the ROS 2 driver's topics.
    """

    parse_params: Callable[..., BaseModel]
    make_service: Callable[..., object]
    driver_ros_keys: Callable[..., list[str]]
