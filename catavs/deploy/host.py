"""One host's part of a deployment: its router and its services, supervised.

:func:`plan_host` turns the manifest into what the host runs: the router config, one client
config file per session (user and password, mode 600, in ``<run dir>/zenoh/``), and a launch of
the host's services with their deployment parameters (real time, watchdogs, state files in the
run dir so that a restarted driver or controller carries on). :func:`deploy_host` runs it under
the supervisor of :mod:`catavs.runtime.launch` (restart with backoff, every change reported)
until Ctrl-C, or with ``until_end`` until the simulator's RunEnd.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from catavs.runtime.launch import LaunchFile
from catavs.runtime.registry import ServiceRegistry

from .manifest import DeployManifest, check_manifest, placement, service_params
from .users import load_users, service_sessions, supervisor_user
from .zenoh_configs import client_config, router_config

__all__ = ["HostPlan", "deploy_host", "plan_host"]

STATE_FILES = ("robot-state.json", "robot-state.json.states", "s_star.json")


@dataclass
class HostPlan:
    host: str
    launch: LaunchFile
    router: dict
    clients: dict[str, dict]  # session (service, process group or supervisor) -> client config
    run_dir: Path
    session_of: dict[str, str] = field(default_factory=dict)  # service -> its session (a group's name)

    def client_files(self) -> dict[str, Path]:
        """Session -> its client config file."""
        return {name: self.run_dir / "zenoh" / f"{name}.json5" for name in self.clients}

    def service_client_files(self) -> dict[str, Path]:
        """Each service (and the supervisor) -> the client config of its session (a process group's
        members share their group's)."""
        files = self.client_files()
        return {**files, **{svc: files[session] for svc, session in self.session_of.items()}}

    @property
    def router_file(self) -> Path:
        return self.run_dir / "zenoh" / "router.json5"

    def write(self) -> None:
        """Write the router and client configs (mode 600: they hold passwords) and clear the state
        of an earlier run (recordings are kept: a new recorder file never replaces one)."""
        from .certs import write_private

        d = self.run_dir / "zenoh"
        d.mkdir(parents=True, exist_ok=True)
        write_private(self.router_file, json.dumps(self.router, indent=1))
        for name, path in self.client_files().items():
            write_private(path, json.dumps(self.clients[name], indent=1))
        for f in STATE_FILES:
            (self.run_dir / f).unlink(missing_ok=True)

    def redacted(self) -> dict:
        """The launch and the configs with every password replaced by ``***`` (``--dry-run``)."""
        def hide(x):
            if isinstance(x, dict):
                return {k: ("***" if k == "password" else hide(v)) for k, v in x.items()}
            return [hide(v) for v in x] if isinstance(x, list) else x
        return {"host": self.host, "launch": self.launch.model_dump(mode="json"), "router": hide(self.router),
                "clients": hide(self.clients)}


def plan_host(m: DeployManifest, base_dir: Path, host: str, run_dir: Path, services: ServiceRegistry) -> HostPlan:
    """What ``host`` runs (the manifest is assumed checked; ``services``: :data:`catavs.services.REGISTRY`)."""
    pl = placement(m, services)
    from .certs import cert_dir

    users = load_users(cert_dir(m, base_dir), host)
    run_dir = run_dir.resolve()
    services = []
    for entry in m.hosts[host].services:
        params = service_params(m, host, entry)
        if entry.service == "simulator":
            params.setdefault("state_file", str(run_dir / "robot-state.json"))
        elif entry.service.startswith("controller-"):
            params.setdefault("s_star_file", str(run_dir / "s_star.json"))
        elif entry.service == "recorder":
            out = Path(params.get("out", f"{host}.mcap"))
            params = {"never_block": True, **params, "out": str(out if out.is_absolute() else run_dir / out),
                      "keep_existing": True}
        if entry.service != "simulator":
            params.pop("wait_for", None)
        services.append({"name": entry.name, "service": entry.service, "params": params,
                         **({"restart": entry.restart.model_dump()} if entry.restart else {}),
                         **({"process": entry.process} if entry.process else {})})
    launch = LaunchFile.model_validate({"name": f"{m.name}-{host}", "router": {"port": m.hosts[host].local_port},
                                        "restart": m.restart.model_dump(), "services": services})
    carried = service_sessions(m, host)
    sessions = [*carried, supervisor_user(host)]
    clients = {name: client_config(m, host, name, users[name]) for name in sessions}
    of = {svc: session for session, names in carried.items() for svc in names}
    return HostPlan(host, launch, router_config(m, host, pl, base_dir, users), clients, run_dir, of)


def deploy_host(m: DeployManifest, base_dir: Path, host: str, run_dir: Path, services: ServiceRegistry, *,
                until_end: bool = False,
                on_event: Callable[[str, str, str], None] | None = None, log_dir: Path | None = None,
                timeout_s: float = 900.0, stop_event=None, allow_plain: bool = False,
                console: Callable[[str], None] | None = None):
    """Run ``host``'s part; with ``until_end`` returns the :class:`~catavs.runtime.run.DistributedRun`
    once the simulator's RunEnd arrives (CatavsError on a problem in the manifest). ``console(line)``
    hears the loop's load and the robot's watchdog (:mod:`catavs.runtime.overload`)."""
    import time

    from catavs.errors import CatavsError
    from catavs.runtime.launch import Launch
    from catavs.runtime.run import run_launch

    if m.ros2_robot and host == "robot":
        raise CatavsError("the robot is a ROS 2 robot: catavs runs nothing there; start its rmw_zenohd with the "
                          "router config of: catavs deploy MANIFEST --host robot --dry-run")
    problems = check_manifest(m, base_dir, services, allow_plain=allow_plain)
    if problems:
        raise CatavsError(f"the manifest has {len(problems)} problem(s); first: {problems[0]} "
                          "(catavs deploy check MANIFEST lists them)")
    plan = plan_host(m, base_dir, host, run_dir, services)
    plan.write()
    probe = json.dumps(plan.clients[supervisor_user(host)])
    options = {"router_json5": json.dumps(plan.router), "probe_json5": probe,
               "client_configs": plan.service_client_files()}
    log_dir = log_dir or run_dir / "logs"
    if until_end:
        return run_launch(plan.launch, m.robot_kind, on_event=on_event, log_dir=log_dir, timeout_s=timeout_s,
                          launch_options=options, session_json5=probe, console=console)
    from contextlib import nullcontext

    from catavs.runtime.overload import console_watch
    from catavs.runtime.run import realtime_launch

    with Launch(plan.launch, on_event, log_dir=log_dir, **options) as lx, \
            (console_watch(lx.port, m.robot_kind, console, config_json5=probe, realtime=realtime_launch(plan.launch))
             if console is not None else nullcontext()):
        while stop_event is None or not stop_event.is_set():
            lx.poll()
            time.sleep(0.1)  # supervision period
    return None
