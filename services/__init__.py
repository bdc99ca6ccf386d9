"""catavs.services: the Zenoh services of the pipeline, thin wrappers over :mod:`catavs.pipeline`.

Data flows one way: camera -> tracker -> features -> controller -> simulator, the simulator's view
closing the loop into the camera; the recorder takes everything under ``catavs/**``. Each is a
:class:`catavs.runtime.service.Service` with a closed pydantic parameter model, run alone by
``catavs service NAME --set key=value ...`` or as a process of a launch (``catavs up``).
Topics: :mod:`catavs.recording.topics`.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from catavs.errors import CatavsError, first_error
from catavs.runtime.launch import SERVICE_KINDS as SERVICES  # the launcher's kinds: _factories() builds each
from catavs.runtime.registry import ServiceRegistry

__all__ = ["REGISTRY", "SERVICES", "driver_ros_keys", "make_service", "params_model", "parse_params",
           "run_named_service"]


class RecorderParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    out: str = Field("run.mcap", description="MCAP file to write (split: <stem>-000.mcap, ...).")
    key_expr: str = Field("catavs/**", description="What to record.")
    split_mb: float | None = Field(None, gt=0)
    chunk_kb: int = Field(1024, gt=0)
    keep_existing: bool = Field(False, description="Never write over an existing file (a restarted recorder "
                                "writes <stem>.1.mcap, ...).")
    view: bool = Field(False, description="Also write the viewer's transforms, scene, image annotations and "
                       "calibration (catavs/<robot>/view/...).")
    zid: str | None = Field(None, pattern="^[0-9a-f]{1,32}$", description="Fixed Zenoh id (set by the launch "
                            "with never_block).")
    never_block: bool = Field(False, description="The launch's router drops, never blocks, what this recorder "
                              "cannot take (real time; gaps counted). Off: lossless (lock-step runs, datasets).")
    queue_mb: float = Field(256.0, gt=0, description="The recorder's own queue, in MB (then the oldest is dropped).")


def _factories() -> dict[str, tuple[type[BaseModel], Callable]]:
    from .camera import CameraParams, CameraService
    from .controller import ArmControllerService, ControllerParams, PioneerControllerService
    from .features import FeaturesParams, FeaturesService
    from .ros2_robot import Ros2RobotParams, Ros2RobotService
    from .simulator import SimulatorParams, SimulatorService
    from .tracker import TrackerParams, TrackerService

    return {
        "camera": (CameraParams, CameraService),
        "tracker": (TrackerParams, TrackerService),
        "features": (FeaturesParams, FeaturesService),
        "controller-arm": (ControllerParams, ArmControllerService),
        "controller-pioneer": (ControllerParams, PioneerControllerService),
        "simulator": (SimulatorParams, SimulatorService),
        "recorder": (RecorderParams, None),
        "ros2-robot": (Ros2RobotParams, Ros2RobotService),
    }


def params_model(kind: str) -> type[BaseModel]:
    """The parameter model of service ``kind`` (its ``--set`` keys); CatavsError for an unknown kind."""
    factories = _factories()
    if kind not in factories:
        import difflib

        near = difflib.get_close_matches(kind, list(SERVICES), n=1)
        hint = f" (did you mean {near[0]}?)" if near else ""
        raise CatavsError(f"unknown service {kind!r}{hint}; services: {', '.join(SERVICES)}")
    return factories[kind][0]


def parse_params(kind: str, params: dict) -> BaseModel:
    """The validated parameters of service ``kind``; CatavsError naming the bad field."""
    model = params_model(kind)
    try:
        return model.model_validate(params)
    except ValidationError as exc:
        raise CatavsError(f"service {kind}: parameter {first_error(exc, '(params)', model=model)}") from None


def make_service(kind: str, params: dict, name: str | None = None, scenario=None):
    """The service object of ``kind`` (not the recorder) with ``params``; ``scenario``, a constructed
    scenario, replaces the one ``params`` would name (the simulator takes only a name)."""
    p = parse_params(kind, params)
    factory = _factories()[kind][1]
    service = factory(p) if scenario is None else factory(p, scenario)
    if name:
        service.name = name
    return service


def driver_ros_keys(scenario, params) -> list[str]:
    """The Zenoh keys of the ROS 2 driver's topics (:func:`catavs.services.ros2_driver.driver_ros_keys`)."""
    from .ros2_driver import driver_ros_keys as keys

    return keys(scenario, params)


REGISTRY = ServiceRegistry(parse_params=parse_params, make_service=make_service, driver_ros_keys=driver_ros_keys)
"""The services, as the launcher and the deployment take them (:mod:`catavs.runtime.registry`)."""


def run_named_service(kind: str, params: dict, port: int, namespace: str | None = None,
                      name: str | None = None, stop_event=None, config=None) -> dict:
    """Run service ``kind`` until SIGINT/SIGTERM (or ``stop_event``); returns its final counters.
    ``config`` (a zenoh.Config) replaces the loopback client config of ``port``."""
    from catavs.runtime.recorder import run_recorder
    from catavs.runtime.service import run_service

    stop_event = stop_event if stop_event is not None else threading.Event()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(signum, lambda *_: stop_event.set())
    if kind == "recorder":
        p = parse_params(kind, params)
        Path(p.out).parent.mkdir(parents=True, exist_ok=True)
        return run_recorder(p.out, port, stop_event, namespace=namespace, key_expr=p.key_expr, name=name or "recorder",
                            split_bytes=int(p.split_mb * 1e6) if p.split_mb else None, chunk_size=p.chunk_kb * 1024,
                            config=config, keep_existing=p.keep_existing, view=p.view, zid=p.zid,
                            drop_when_full=p.never_block, queue_bytes=int(p.queue_mb * 1e6))
    service = make_service(kind, params, name)
    for obj in (service, getattr(service, "driver", None)):  # ROS 2 sessions default to the catavs router
        if hasattr(obj, "router_port"):
            obj.router_port = port
    return run_service(service, port, stop_event, namespace, config=config)
