"""The deployment manifest: two hosts (robot, base), the services placed on each, the link.

Example (``catavs/deploy/examples/arm-two-hosts.yaml``)::

    name: arm-two-hosts
    params: {scenario: arm-eye-in-hand}
    hosts:
      robot:
        address: 10.77.0.1          # where the base reaches the robot (the robot's router listens)
        local_port: 7450            # this host's services connect to tcp/127.0.0.1:7450
        services:
          - {name: camera, service: camera, params: {format: jpeg}}
          - {name: simulator, service: simulator}
      base:
        address: 10.77.0.2
        local_port: 7450
        services: [...]             # tracker, features, controller-arm, recorder
    link:
      port: 7447                    # TLS port of the robot's router
      certs: certs                  # catavs certs make MANIFEST writes them (relative to the manifest)
      topics: [catavs/arm/camera/*, catavs/arm/controller/*, catavs/arm/sim/*]
      images: {format: jpeg, jpeg_quality: 80, scale: 1.0}
      lease_ms: 1000
    watchdog: {command_timeout_ms: 200, feature_timeout_ms: 200}

The robot's router listens for the base on ``tls/<robot address>:<link.port>`` (mutual TLS, and
the base's router logs in with a user name and password); each host's services are Zenoh clients
of their own router on 127.0.0.1, each logging in as its own service name. Only the key
expressions in ``link.topics`` (plus liveliness and status) cross the link; on each router only a
service that publishes a topic may put on it (access control, default deny), so only the base's
controller can send the robot velocity commands. Runs are real time: the simulator (the robot's
driver) stops the robot when commands stop for ``command_timeout_ms`` or the controller's
liveliness token goes (link down), the controller stops commanding when features are stale or
lines lost; both resume.

:func:`check_manifest` lists every problem (a service placed nowhere or twice, a topic nobody
publishes, a topic needed across the link but not listed, missing or expired certificates).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from catavs.errors import CatavsError
from catavs.feature_sets import NORMAL_SETS
from catavs.runtime.config import endpoint_of
from catavs.runtime.launch import RestartPolicy, ServiceEntry
from catavs.runtime.registry import ServiceRegistry

__all__ = ["HOSTS", "DeployManifest", "HostSpec", "Placement", "check_manifest", "load_manifest", "placement"]

HOSTS = ("robot", "base")
_ROBOT_SIDE = {"camera", "simulator"}  # what a robot carries (the driver and its camera)


def _first_error(err: ValueError) -> str:
    """The first message of a pydantic ValidationError (or the error's text), one line."""
    errors = getattr(err, "errors", None)
    msg = errors()[0]["msg"] if callable(errors) and errors() else str(err)
    return msg.removeprefix("Value error, ").splitlines()[0]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class HostSpec(_Strict):
    kind: Literal["catavs", "ros2"] = Field("catavs", description="robot only: ros2 = a ROS 2 robot running "
                                            "rmw_zenohd (router on link.port) and its own drivers, no catavs "
                                            "service; the base drives it with the simulator's driver: ros2.")
    address: str = Field(description="Address of the host on the link: IPv4, IPv6 or a host name "
                         "(the user's own network; checked for form).")
    local_port: int = Field(7450, ge=1, le=65535, description="Router port on 127.0.0.1 for this host's services.")
    services: list[ServiceEntry] = Field(default_factory=list)


class ImageLink(_Strict):
    format: Literal["raw", "jpeg", "png"] = "jpeg"
    jpeg_quality: int = Field(80, ge=1, le=100)
    scale: float = Field(1.0, gt=0, le=1, description="Downsampling of the images sent over the link.")


class LinkSpec(_Strict):
    port: int = Field(7447, ge=1, le=65535, description="TLS port of the robot's router.")
    certs: str = Field("certs", description="Directory of ca.pem, <host>.pem/.key, users (catavs certs make).")
    topics: list[str] = Field(min_length=1, description="Key expressions allowed across the link.")
    images: ImageLink = ImageLink()
    lease_ms: int = Field(1000, ge=100, description="A silent link is declared down after this long.")
    when_full: Literal["drop", "block"] = Field(
        "drop", description="What crosses the link when its queue is full (the link cut or too slow): dropped, "
        "so no sender on either host ever waits for the link (the robot's watchdog stops it when commands stop), "
        "or block: the senders wait (Zenoh's BLOCK congestion control, a driver's tick included).")
    tls: bool = Field(True, description="Mutual TLS on the link. false (plain TCP, the routers told apart by "
                      "their Zenoh ids only) exists to measure what TLS costs: catavs bench faults.")


class WatchdogSpec(_Strict):
    command_timeout_ms: float = Field(200.0, gt=0, description="Robot: stop when commands stop this long.")
    feature_timeout_ms: float = Field(200.0, gt=0, description="Controller: stop commanding when features "
                                      "are older than this.")


class DeployManifest(_Strict):
    name: str = Field(min_length=1)
    params: dict = Field(default_factory=dict, description="Given to every service that takes them (scenario, seed).")
    hosts: dict[Literal["robot", "base"], HostSpec]
    link: LinkSpec
    watchdog: WatchdogSpec = WatchdogSpec()
    restart: RestartPolicy = RestartPolicy(max_restarts=10, backoff_s=0.25, backoff_max_s=4.0)

    @model_validator(mode="after")
    def _shape(self) -> DeployManifest:
        import zenoh

        for t in self.link.topics:
            try:
                zenoh.KeyExpr(t)
            except zenoh.ZError:
                raise ValueError(f"link.topics: {t!r} is not a Zenoh key expression") from None
        reserved = {"link-base", "supervisor-robot", "supervisor-base"}
        missing = [h for h in HOSTS if h not in self.hosts]
        if missing:
            raise ValueError(f"hosts: {', '.join(missing)} missing (a deployment has a robot and a base)")
        for h, spec in self.hosts.items():
            try:
                endpoint_of("tcp", spec.address, self.link.port)
            except CatavsError as err:
                raise ValueError(f"hosts.{h}.address: {err}") from None
        if self.hosts["base"].kind != "catavs":
            raise ValueError("hosts.base.kind: only the robot can be a ROS 2 robot")
        if self.hosts["robot"].kind == "ros2" and self.hosts["robot"].services:
            raise ValueError("hosts.robot.services: a ROS 2 robot runs no catavs service (its rmw_zenohd and "
                             "drivers are its own); place every service on the base")
        names = [s.name for spec in self.hosts.values() for s in spec.services]
        bad = sorted(n for n in names if "/" in n or n in reserved)
        if bad:
            raise ValueError(f"service names must be one key chunk and not {', '.join(sorted(reserved))}: "
                             f"{', '.join(bad)}")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"service names must be unique across hosts; repeated: {', '.join(dup)}")
        groups = {h: {s.process for s in spec.services if s.process} for h, spec in self.hosts.items()}
        both = sorted(groups["robot"] & groups["base"])
        if both:
            raise ValueError(f"process group {both[0]!r} is on both hosts: a process runs on one host")
        bad = sorted(g for gs in groups.values() for g in gs if g in reserved or g in names)
        if bad:  # a group logs in as one session named after it (catavs.deploy.users.session_of)
            raise ValueError(f"process group {bad[0]!r} is named like a service or a reserved user: rename it")
        from catavs.runtime.launch import LaunchFile

        for h, spec in self.hosts.items():  # the launch's own rules of groups (one restart policy, no cycle)
            if groups[h]:
                try:
                    LaunchFile.model_validate({"name": h, "services": [s.model_dump() for s in spec.services]})
                except ValueError as err:
                    raise ValueError(f"hosts.{h}.services: {_first_error(err)}") from None
        return self

    # where things are -----------------------------------------------------------------------------
    def host_of(self, name: str) -> str | None:
        for h, spec in self.hosts.items():
            if any(s.name == name for s in spec.services):
                return h
        return None

    def entries(self) -> list[tuple[str, ServiceEntry]]:
        return [(h, s) for h, spec in self.hosts.items() for s in spec.services]

    @property
    def ros2_robot(self) -> bool:
        """The robot is a ROS 2 robot (rmw_zenohd on ``link.port``), driven from the base."""
        return self.hosts["robot"].kind == "ros2"

    def ros2_endpoint(self) -> str:
        """Where the base's ROS 2 driver reaches the robot's rmw_zenohd (client mode)."""
        return endpoint_of("tls" if self.link.tls else "tcp", self.hosts["robot"].address, self.link.port)

    @property
    def robot_kind(self) -> str:
        from catavs.runner.robots import robot_of
        from catavs.scenario import load_scenario

        return robot_of(load_scenario(self.params.get("scenario", "arm-eye-in-hand")))


def load_manifest(path: str | Path) -> tuple[DeployManifest, Path]:
    """The manifest at ``path`` and its directory; CatavsError (one line) when missing, not YAML or
    invalid."""
    from catavs.runtime.launch import load_yaml_model

    return load_yaml_model(path, DeployManifest, "manifest"), Path(path).resolve().parent


@dataclass
class Placement:
    """What each placed service publishes and subscribes (concrete keys / key expressions), and
    what must cross the link."""

    publishes: dict[str, list[str]] = field(default_factory=dict)   # service -> keys
    subscribes: dict[str, list[str]] = field(default_factory=dict)  # service -> key expressions
    host: dict[str, str] = field(default_factory=dict)              # service -> host
    crossing: list[tuple[str, str, str, str]] = field(default_factory=list)  # (key, from host, publisher, subscriber)


def service_params(m: DeployManifest, host: str, entry: ServiceEntry) -> dict:
    """The parameters ``entry`` runs with in deployment ``m``: the common ones it takes, the link's
    image settings (camera), real-time mode, watchdogs, who the simulator waits for and watches."""
    common = {} if entry.service == "recorder" else {k: v for k, v in m.params.items() if k in ("scenario", "seed")}
    extra: dict = {}
    if entry.service == "camera":
        img = m.link.images
        extra = {"format": img.format, "jpeg_quality": img.jpeg_quality, "scale": img.scale, "init_every_frame": True,
                 "newest_view": True}  # real time: a camera behind the driver renders the newest pose
    elif entry.service == "simulator":
        others = [s.name for _, s in m.entries() if s.name != entry.name]
        controllers = [s.name for _, s in m.entries() if s.service.startswith("controller-")]
        extra = {"mode": "realtime", "wait_for": others, "watch": controllers,
                 "command_timeout_s": m.watchdog.command_timeout_ms / 1000.0}
        if m.ros2_robot:  # the base drives the ROS 2 robot: connect to its rmw_zenohd (client mode)
            from .zenoh_configs import ros2_driver_id

            ros2 = dict(entry.params.get("ros2", {}))
            ros2.setdefault("connect", [m.ros2_endpoint()])
            ros2.setdefault("zenoh_id", ros2_driver_id(m))
            extra.update(driver="ros2")
            return {**common, **extra, **entry.params, "ros2": ros2}
    elif entry.service.startswith("controller-"):
        extra = {"on_loss": "hold", "feature_timeout_s": m.watchdog.feature_timeout_ms / 1000.0}
    return {**common, **extra, **entry.params}


def placement(m: DeployManifest, services: ServiceRegistry) -> Placement:
    """The topics of every placed service (from the services themselves, built by ``services``:
    :data:`catavs.services.REGISTRY`) and the crossings."""
    import zenoh

    pl = Placement()
    for host, entry in m.entries():
        pl.host[entry.name] = host
        if entry.service == "recorder":
            pl.publishes[entry.name], pl.subscribes[entry.name] = [], []
            continue
        params = {k: v for k, v in service_params(m, host, entry).items() if k not in ("state_file", "s_star_file")}
        svc = services.make_service(entry.service, params, entry.name)
        pl.publishes[entry.name] = list(svc.outputs)
        pl.subscribes[entry.name] = [key for key, _ in svc.inputs]
    for sub, exprs in pl.subscribes.items():
        for expr in exprs:
            for pub, keys in pl.publishes.items():
                for key in keys:
                    if pl.host[pub] != pl.host[sub] and zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key)):
                        pl.crossing.append((key, pl.host[pub], pub, sub))
    return pl


def _check_ros2(m: DeployManifest, base_dir: Path, kinds: set[str], needed: set[str],
                services: ServiceRegistry) -> list[str]:
    """check_manifest for a ROS 2 robot: every service on the base, the driver ros2 (its parameters
    valid), link.topics covering the driver's ROS 2 keys and ``@ros2_lv/<domain>/**`` (the rules of
    the robot's rmw_zenohd), the link plain TCP (the driver's session has no TLS), the base's
    certificates and users."""
    import zenoh

    from .certs import check_certs
    from .users import check_users

    problems: list[str] = []
    sims = [(h, e) for h, e in m.entries() if e.service == "simulator"]
    params = None
    for h, e in sims:
        try:
            params = services.parse_params("simulator", service_params(m, h, e))
        except CatavsError as err:
            problems.append(f"hosts.{h}.services ({e.name}): {err}")
    if params is not None and params.ros2.image_topic:
        needed = needed - {"camera"}  # the robot's camera, through the driver
    for kind in sorted(needed - kinds):
        problems.append(f"service {kind} is placed nowhere: add it to hosts.base.services")
    if params is None:
        return problems
    problems += pose_source_problems(load_scenario_of(m))
    keys = services.driver_ros_keys(load_scenario_of(m), params.ros2)
    listed = [zenoh.KeyExpr(t) for t in m.link.topics]
    for key in keys:
        if not any(t.includes(zenoh.KeyExpr(key)) for t in listed):
            problems.append(f"link.topics: the driver's ROS 2 key {key} is not covered (add {key.split('/')[0]}/**)")
    if m.link.tls:
        problems.append("link.tls: the driver's session to the robot's rmw_zenohd is plain TCP (rmw_zenohd's "
                        "default); set link.tls: false and keep that link on the robot's own network")
    from .zenoh_configs import rmw_zenohd_config

    try:  # the robot's router config must be one Zenoh takes
        zenoh.Config.from_json5(json.dumps(rmw_zenohd_config(m)))
    except zenoh.ZError as exc:
        problems.append(f"the robot's rmw_zenohd config is refused by Zenoh: {str(exc).splitlines()[0][:200]}")
    cert_dir = base_dir / m.link.certs
    problems += check_certs(cert_dir, {"base": m.hosts["base"].address})
    problems += check_users(cert_dir, m)
    return problems


def pose_source_problems(scenario) -> list[str]:
    """A real robot gives no ``sim/view``: an arm scenario whose model needs the current pose of
    the lines (``interaction`` current / mean / hybrid / estimated, or ``features`` sphere / invariant,
    whose first orientation is the model's at the current pose) must take it
    from the lines (``control.pose_source: lines``, :mod:`catavs.pose_lines`). One sentence, or none."""
    ctrl = scenario.control
    if getattr(ctrl, "pose_source", None) != "view":  # lines, or a control with no pose source (Pioneer)
        return []
    needs = [f"interaction {ctrl.interaction}"] if ctrl.interaction != "desired" else []
    needs += [f"features {ctrl.features}"] if ctrl.features in NORMAL_SETS else []
    if not needs:
        return []
    return [f"scenario {scenario.name}: control {' and '.join(needs)} needs the current pose of the lines, "
            "which a real robot does not give (no sim/view): set control.pose_source: lines"]


def load_scenario_of(m: DeployManifest):
    from catavs.scenario import load_scenario

    return load_scenario(m.params.get("scenario", "arm-eye-in-hand"))


def check_manifest(m: DeployManifest, base_dir: Path, services: ServiceRegistry,
                   allow_plain: bool = False) -> list[str]:
    """Every problem with ``m`` (empty: deployable), one sentence each; ``services``
    (:data:`catavs.services.REGISTRY`) checks the parameters and builds the services to ask their
    topics. ``allow_plain`` accepts ``link.tls: false`` (the TLS-cost measurement of ``catavs bench faults``)."""
    import zenoh

    from .certs import check_certs

    problems: list[str] = []
    kinds = {s.service for _, s in m.entries()}
    robot = m.robot_kind
    needed = {"camera", "tracker", "features", f"controller-{robot}", "simulator"}
    if m.ros2_robot:
        return _check_ros2(m, base_dir, kinds, needed, services)
    for kind in sorted(needed - kinds):
        problems.append(f"service {kind} is placed nowhere: add it to hosts.robot.services or hosts.base.services")
    for host, entry in m.entries():
        if entry.service in _ROBOT_SIDE and host != "robot":
            problems.append(f"service {entry.name} ({entry.service}) runs on the {host}: it drives or sees the robot, "
                            "place it on the robot")
    bad_params = []
    for host, entry in m.entries():
        try:
            services.parse_params(entry.service, service_params(m, host, entry))
        except CatavsError as err:
            bad_params.append(f"hosts.{host}.services ({entry.name}): {err}")
    if bad_params:  # the services cannot be built to ask them their topics
        return problems + bad_params
    pl = placement(m, services)
    published = [k for keys in pl.publishes.values() for k in keys]
    for sub, exprs in pl.subscribes.items():
        for expr in exprs:
            if not any(zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(k)) for k in published):
                problems.append(f"topic {expr} (subscribed by {sub}) is published by nobody")
    listed = [zenoh.KeyExpr(t) for t in m.link.topics]
    for t in m.link.topics:
        if not any(zenoh.KeyExpr(t).intersects(zenoh.KeyExpr(k)) for k in published):
            problems.append(f"link.topics: {t} is published by nobody")
    for key, src, pub, sub in pl.crossing:
        if not any(t.includes(zenoh.KeyExpr(key)) for t in listed):
            problems.append(f"topic {key}: {pub} on the {src} publishes it for {sub} on the "
                            f"{'base' if src == 'robot' else 'robot'}, but link.topics does not let it cross")
    end = f"catavs/{robot}/sim/end"
    if not any(t.includes(zenoh.KeyExpr(end)) for t in listed):
        problems.append(f"link.topics: {end} must cross (the base's deploy --until-end waits for the run's end)")
    if not m.link.tls and not allow_plain:
        problems.append("link.tls is false: the link would be plain TCP with the routers told apart by their "
                        "Zenoh ids, which anyone can claim; only catavs bench faults uses it (with --allow-plain)")
    from .certs import cert_dir as _cert_dir

    cert_dir = _cert_dir(m, base_dir)
    problems += check_certs(cert_dir, {h: s.address for h, s in m.hosts.items()})
    from .users import check_users

    problems += check_users(cert_dir, m)
    return problems
