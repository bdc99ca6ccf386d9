"""The distributed runtime over Zenoh: configuration, router, services, recorder
(recordings themselves: :mod:`catavs.recording`).

Every session is a Zenoh client or router on explicit ``tcp/127.0.0.1:<port>`` endpoints with
multicast scouting and gossip off (:mod:`.config`). Messages are the JSON of the pydantic models,
their schema named in the Zenoh encoding (:mod:`.service`). Importing this package opens nothing.
"""

from .config import (
    control_key,
    free_port,
    live_key,
    loopback,
    status_key,
    topic,
    validate_endpoint,
    zenoh_config,
)
from .recorder import Recorder, run_recorder
from .router import RouterProcess, run_router, wait_for_router
from .service import DecodeError, Service, StepService, decode, encode, parse_encoding, run_service

__all__ = [
    "DecodeError",
    "Recorder",
    "RouterProcess",
    "Service",
    "StepService",
    "control_key",
    "decode",
    "encode",
    "free_port",
    "live_key",
    "loopback",
    "parse_encoding",
    "run_recorder",
    "run_router",
    "run_service",
    "status_key",
    "topic",
    "validate_endpoint",
    "wait_for_router",
    "zenoh_config",
]
