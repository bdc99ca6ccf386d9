"""Launch files and the supervisor that runs them (``catavs up``, ``catavs demo``).

A launch file (YAML)::

    name: arm-eye-in-hand
    router: {port: 0}            # 0: a free port on 127.0.0.1; the router runs in a child process
    namespace: null              # Zenoh namespace of every service (isolation)
    params: {scenario: arm-eye-in-hand}   # given to every service that takes them
    restart: {policy: on-failure, max_restarts: 3, backoff_s: 0.5, backoff_max_s: 5.0}
    services:
      - {name: camera, service: camera, params: {format: raw}}
      - {name: simulator, service: simulator}       # waits for every other service by default
      - {name: recorder, service: recorder, params: {out: runs/run.mcap}}

Each service runs as its own process, ``python -m catavs.cli service KIND --port P --name NAME
--set key=value ...``, a Zenoh client of the router. The supervisor restarts a service that exits
(policy ``on-failure``: a non-zero exit; ``always``; ``no``) after a backoff that doubles at each
restart up to ``backoff_max_s``, at most ``max_restarts`` times, and reports every change of state.
Recorders with ``never_block`` (deployments: real time) get a fixed Zenoh id and the router a
rule that drops, never blocks, what they cannot take (gaps counted); other recorders (lock-step
runs, datasets) are lossless. The router is supervised the same way (the launch's policy): a
router that dies is restarted on its port, the clients reconnect by themselves and the
lock-step loop resumes (the simulator re-sends a view nobody answered).

Each child runs in its own process group (a terminal's Ctrl-C reaches only the supervisor, which
stops them in order) and dies with the supervisor even when it is SIGKILLed
(``PR_SET_PDEATHSIG``: SIGTERM, which every service handles as a clean stop).

Process groups (composition, :mod:`catavs.runtime.compose`): entries with the same ``process:
<group>`` run in ONE child process, ``python -m catavs.cli service-group --group GROUP --member
JSON ...``, on one Zenoh session; a member publishing on a key another member takes hands the
message object over directly (no encoding, no hop), then puts it for outside subscribers::

      - {name: camera, service: camera, process: pipeline}
      - {name: tracker, service: tracker, process: pipeline}

Every member keeps its name, liveliness token, status and counters; the launch supervises the
group as one child (its events name the group, ``states()`` and ``pid()`` each member; log
``<group>.log``), with one restart
policy (the members' must agree), and stops it at the rank of its earliest-stopping member. Refused
at load (one line): a group holding a recorder or ``ros2-robot`` (they run their own sessions), a
group whose kinds form a cycle through the simulator (data flows one way), a group named like a
service outside it, two group names that differ only in case, members with different restart
policies.

Stopping (:meth:`Launch.stop`) goes in reverse data order, one stage at a time: the simulator
(the robot's driver: zero velocity, Watchdog "stopped: shutdown") first, then the controllers,
features, tracker, camera, and the recorder last (so it receives everything and finishes its
file); each gets SIGTERM, a wait, then SIGKILL; then the router. A process already dead is only
reaped. :func:`shutdown_signals` turns SIGTERM, SIGHUP and SIGINT into :class:`Shutdown` in the
supervisor (``catavs up``, ``catavs deploy``), which leaves through that stop and exits 0.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from catavs.errors import CatavsError, first_error

from .config import _check_key, free_port
from .registry import ServiceRegistry
from .router import RouterProcess, die_with_parent

__all__ = ["Launch", "LaunchFile", "ServiceEntry", "check_launch", "default_launch", "load_launch"]
__all__ = ["Launch", "LaunchFile", "ServiceEntry", "Shutdown", "default_launch", "load_launch", "shutdown_signals"]

#: Stop order (reverse data order: the robot first, the recorder last); lower stops first.
_STOP_RANK = {"simulator": 0, "controller-arm": 1, "controller-pioneer": 1, "features": 2, "tracker": 3,
              "camera": 4, "recorder": 5}

#: Which kinds feed which (a kind's outputs reach the next kinds' inputs; the simulator's view may
#: reach a controller that estimates depth): a process group must not form a cycle in it.
_DATA_FLOW = {"camera": {"tracker"}, "tracker": {"features"}, "features": {"controller-arm", "controller-pioneer"},
              "controller-arm": {"simulator"}, "controller-pioneer": {"simulator"},
              "simulator": {"camera", "controller-arm", "controller-pioneer"}}
#: Kinds that cannot share a process (they open their own sessions).
ALONE_KINDS = ("recorder", "ros2-robot")

SERVICE_KINDS = ("camera", "tracker", "features", "controller-arm", "controller-pioneer", "simulator", "recorder",
                 "ros2-robot")
_SCENARIO_PARAMS = {"scenario", "seed"}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RestartPolicy(_Strict):
    policy: Literal["no", "on-failure", "always"] = "on-failure"
    max_restarts: int = Field(3, ge=0)
    backoff_s: float = Field(0.5, ge=0)
    backoff_max_s: float = Field(5.0, ge=0)


class RouterSpec(_Strict):
    port: int = Field(0, ge=0, le=65535, description="0: a free port.")
    start_timeout_s: float = Field(30.0, gt=0, description="How long the router may take to accept clients "
                                   "(a loaded machine: 15 s seen).")


class ServiceEntry(_Strict):
    name: str = Field(min_length=1)
    service: Literal[SERVICE_KINDS]  # type: ignore[valid-type]
    params: dict = Field(default_factory=dict)
    restart: RestartPolicy | None = None
    process: str | None = Field(None, min_length=1, description="Process group: entries with the same group run "
                                "in one process, messages handed between them (catavs.runtime.compose).")

    @model_validator(mode="after")
    def _name(self) -> ServiceEntry:
        try:
            _check_key(self.name, "service name")
            if self.process is not None and "/" in _check_key(self.process, "process group"):
                raise CatavsError(f"process group {self.process!r} is not a plain name: no /")
        except CatavsError as err:
            raise ValueError(str(err)) from None
        if self.process is not None and self.service in ALONE_KINDS:
            raise ValueError(f"a {self.service} cannot join a process group ({self.process}): it runs its own "
                             "Zenoh sessions; remove its process field")
        return self


class LaunchFile(_Strict):
    name: str = Field(min_length=1)
    router: RouterSpec = RouterSpec()
    namespace: str | None = None
    params: dict = Field(default_factory=dict)
    restart: RestartPolicy = RestartPolicy()
    services: list[ServiceEntry] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> LaunchFile:
        names = [s.name for s in self.services]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"service names must be unique; repeated: {', '.join(dup)}")
        if self.namespace is not None:
            try:
                _check_key(self.namespace, "namespace")
            except CatavsError as err:
                raise ValueError(str(err)) from None
        _check_groups(self)
        return self

    def groups(self) -> dict[str, list[ServiceEntry]]:
        """The process groups (module doc): group name -> its entries, in launch order."""
        out: dict[str, list[ServiceEntry]] = {}
        for s in self.services:
            if s.process is not None:
                out.setdefault(s.process, []).append(s)
        return out

    def params_of(self, entry: ServiceEntry) -> dict:
        """The parameters ``entry`` runs with: the launch's common ones it takes, then its own;
        the simulator waits for every other service unless told otherwise."""
        common = {} if entry.service == "recorder" else {k: v for k, v in self.params.items() if k in _SCENARIO_PARAMS}
        params = {**common, **entry.params}
        if entry.service == "simulator" and "wait_for" not in params:
            params["wait_for"] = [s.name for s in self.services if s.name != entry.name]
        return params


def _check_groups(launch: LaunchFile) -> None:
    """ValueError (one line) for a process group the launch cannot run (module doc)."""
    groups = launch.groups()
    folded: dict[str, str] = {}
    for g, members in groups.items():
        other = folded.setdefault(g.casefold(), g)
        if other != g:
            raise ValueError(f"process groups {other!r} and {g!r} differ only in case: spell the group one way")
        outside = [s.name for s in launch.services if s.name == g and s.process != g]
        if outside:
            raise ValueError(f"process group {g!r} has the name of a service outside it: rename the group")
        restarts = {m.restart for m in members}
        if len(restarts) > 1:
            raise ValueError(f"process group {g!r}: its services give different restart policies; the group is "
                             "one process: give it one (or none)")
        kinds = [m.service for m in members]
        cycle = _kind_cycle(kinds)
        if cycle:
            raise ValueError(f"process group {g!r}: data would flow in a cycle ({' -> '.join(cycle)}); "
                             "run the simulator in another process")


def _kind_cycle(kinds: list[str]) -> list[str] | None:
    """A cycle of :data:`_DATA_FLOW` within ``kinds`` (as a path of kinds), or None."""
    present = set(kinds)
    for start in sorted(present):
        stack = [(start, [start])]
        while stack:
            kind, path = stack.pop()
            for nxt in sorted(_DATA_FLOW.get(kind, set()) & present):
                if nxt == start:
                    return [*path, start]
                if nxt not in path:
                    stack.append((nxt, [*path, nxt]))
    return None


def load_yaml_model(path: str | Path, model: type[BaseModel], what: str) -> BaseModel:
    """``model`` validated from the YAML file at ``path``; CatavsError (one line, naming ``what``
    and the first bad field) when the file is missing, not YAML, or invalid."""
    p = Path(path)
    if not p.is_file():
        raise CatavsError(f"{what} {str(p)!r} not found")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CatavsError(f"{what} {p}: not valid YAML ({type(exc).__name__})") from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise CatavsError(f"{what} {p}: {first_error(exc, model=model)}") from None


def load_launch(path: str | Path, services: ServiceRegistry) -> LaunchFile:
    """The launch file at ``path``, every service's parameters checked by ``services``
    (:data:`catavs.services.REGISTRY`); CatavsError (one line) when missing, not YAML, or invalid."""
    p = Path(path)
    return check_launch(load_yaml_model(p, LaunchFile, "launch file"), p, services)


def check_launch(launch: LaunchFile, p: str | Path, services: ServiceRegistry) -> LaunchFile:
    """``launch`` with every service's parameters checked by ``services``; CatavsError (one line)
    naming the entry."""
    for i, entry in enumerate(launch.services):
        try:
            services.parse_params(entry.service, launch.params_of(entry))
        except CatavsError as err:
            raise CatavsError(f"launch file {p}: services.{i} ({entry.name}): {err}") from None
    return launch


def default_launch(scenario: str, record: str | None = "runs/{name}.mcap", camera_format: str = "raw",
                   jpeg_quality: int | None = None, max_steps: int | None = None,
                   simulator_params: dict | None = None, driver: str = "simulator",
                   compose: bool | tuple[str, ...] = False) -> LaunchFile:
    """The launch of a built-in scenario: camera, tracker, features, the robot's controller, the
    simulator (lock-step; ``max_steps`` caps the run) and a recorder writing ``record`` (None: no
    recorder); ``simulator_params`` override the simulator's (e.g. ``mode: realtime``).
    ``driver="ros2"``: the simulator drives, in real time, a ROS 2 robot over rmw_zenoh's
    wire format, played by ``ros2-robot`` (the simulator presenting itself as a ROS 2 robot).
    ``compose``: camera, tracker, features and the controller in one process group, ``pipeline``
    (module doc: messages handed between them, the simulator and the recorder apart); a tuple of
    service names (``"controller"`` for the robot's controller): those only."""
    from catavs.runner.robots import robot_of
    from catavs.scenario import load_scenario

    robot = robot_of(load_scenario(scenario))
    services = [
        {"name": "camera", "service": "camera", "params": {"format": camera_format,
                                                           **({"jpeg_quality": jpeg_quality} if jpeg_quality else {})}},
        {"name": "tracker", "service": "tracker"},
        {"name": "features", "service": "features"},
        {"name": f"controller-{robot}", "service": f"controller-{robot}"},
        {"name": "simulator", "service": "simulator",
         "params": {"mode": "lockstep", **({"max_steps": max_steps} if max_steps else {}),
                    **(simulator_params or {})}},
    ]
    if compose:
        names = [s["name"] for s in services[:4]]
        chosen = names if compose is True else [f"controller-{robot}" if n == "controller" else n for n in compose]
        unknown = sorted(set(chosen) - set(names))
        if unknown:
            raise CatavsError(f"process group: {', '.join(unknown)} not among {', '.join(names)}")
        for s in services[:4]:
            if s["name"] in chosen:
                s["process"] = "pipeline"
    if driver == "ros2":
        services[-1]["params"].update(mode="realtime", driver="ros2")
        services.append({"name": "ros2-robot", "service": "ros2-robot"})
    elif driver != "simulator":
        raise CatavsError(f"driver {driver!r}: use simulator or ros2")
    if record is not None:
        services.append({"name": "recorder", "service": "recorder", "params": {"out": record.format(name=scenario)}})
    return LaunchFile.model_validate({"name": scenario, "params": {"scenario": scenario}, "services": services})


#: The kinds ``catavs up --compose`` puts in one process group (the simulator and recorder stay apart).
PIPELINE_KINDS = ("camera", "tracker", "features", "controller-arm", "controller-pioneer")


def composed(launch: LaunchFile, group: str = "pipeline") -> LaunchFile:
    """``launch`` with its pipeline services (:data:`PIPELINE_KINDS`) not already in a group put in
    process group ``group`` (``catavs up --compose``); validated again (CatavsError, one line)."""
    data = launch.model_dump()
    for entry in data["services"]:
        if entry["service"] in PIPELINE_KINDS and entry.get("process") is None:
            entry["process"] = group
    try:
        return LaunchFile.model_validate(data)
    except ValidationError as exc:
        raise CatavsError(f"--compose: {first_error(exc, model=LaunchFile)}") from None


@dataclass
class _Proc:
    entry: ServiceEntry
    params: dict
    policy: RestartPolicy
    popen: subprocess.Popen | None = None
    restarts: int = 0
    restart_at: float | None = None
    state: str = "starting"
    exit_codes: list[int] = field(default_factory=list)
    group: str | None = None  # a process group's name; then ``entry`` is its first member
    members: list[tuple[ServiceEntry, dict]] = field(default_factory=list)  # a group's (entry, params)

    @property
    def name(self) -> str:
        """The child's name: its service's, or its process group's."""
        return self.group or self.entry.name

    @property
    def names(self) -> list[str]:
        """The services the child runs."""
        return [m.name for m, _ in self.members] if self.group else [self.entry.name]

    @property
    def rank(self) -> int:
        """Stop rank (:data:`_STOP_RANK`): a group's earliest-stopping member's."""
        entries = [m for m, _ in self.members] if self.group else [self.entry]
        return min(_STOP_RANK.get(m.service, 4) for m in entries)


class Launch:
    """Runs a :class:`LaunchFile`: ``start()``, ``poll()`` (supervise; returns events),
    ``stop()``; a context manager. ``on_event(name, state, detail)`` hears every change."""

    def __init__(self, launch: LaunchFile, on_event: Callable[[str, str, str], None] | None = None,
                 log_dir: str | Path | None = None, *, router_json5: str | None = None,
                 probe_json5: str | None = None, client_configs: dict[str, Path] | None = None) -> None:
        """``router_json5``, ``probe_json5`` and ``client_configs`` (service name -> client config
        file) replace the loopback configs: a deployment's host (:mod:`catavs.deploy.host`)."""
        self.launch = launch
        self.router_json5, self.probe_json5 = router_json5, probe_json5
        self.client_configs = client_configs or {}
        self.port = launch.router.port or free_port()
        self.on_event = on_event or (lambda *a: None)
        self.log_dir = Path(log_dir) if log_dir else None
        self.router: RouterProcess | None = None
        self.router_restarts = 0
        self.procs: list[_Proc] = []
        groups: dict[str, _Proc] = {}
        for e in launch.services:
            if e.process is None:
                self.procs.append(_Proc(e, launch.params_of(e), e.restart or launch.restart))
            elif e.process in groups:
                groups[e.process].members.append((e, launch.params_of(e)))
            else:  # a process group: one child, at its first member's place
                groups[e.process] = _Proc(e, {}, e.restart or launch.restart, group=e.process,
                                          members=[(e, launch.params_of(e))])
                self.procs.append(groups[e.process])
        for g, proc in groups.items():
            configs = {str(self.client_configs.get(n)) for n in proc.names}
            if len(configs) > 1:
                raise CatavsError(f"process group {g}: its services have different client configs (users); "
                                  "one process has one session: run them apart")
        from .recorder import recorder_zid

        for proc in self.procs:  # never_block recorders: a fixed Zenoh id, the router drops rather than block
            if proc.entry.service == "recorder" and proc.params.get("never_block"):
                proc.params.setdefault("zid", recorder_zid(proc.entry.name, self.port))
        self.recorder_zids = [p.params["zid"] for p in self.procs if p.params.get("zid")]

    def __enter__(self) -> Launch:
        try:
            self.start()
        except BaseException:  # a failed or interrupted start leaves nothing running
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def command(self, proc: _Proc) -> list[str]:
        if proc.group is not None:
            return self._group_command(proc)
        cmd = [sys.executable, "-m", "catavs.cli", "service", proc.entry.service, "--port", str(self.port),
               "--name", proc.entry.name]
        if self.launch.namespace:
            cmd += ["--namespace", self.launch.namespace]
        if proc.entry.name in self.client_configs:
            cmd += ["--zenoh-config", str(self.client_configs[proc.entry.name])]
        for key, value in proc.params.items():
            cmd += ["--set", f"{key}={json.dumps(value)}"]
        return cmd

    def _group_command(self, proc: _Proc) -> list[str]:
        cmd = [sys.executable, "-m", "catavs.cli", "service-group", "--port", str(self.port), "--group", proc.group]
        if self.launch.namespace:
            cmd += ["--namespace", self.launch.namespace]
        if proc.entry.name in self.client_configs:
            cmd += ["--zenoh-config", str(self.client_configs[proc.entry.name])]
        for entry, params in proc.members:
            cmd += ["--member", json.dumps({"name": entry.name, "service": entry.service, "params": params})]
        return cmd

    def start(self) -> None:
        self._start_router()
        for proc in self.procs:
            self._spawn(proc)

    def _start_router(self) -> None:
        self.router = RouterProcess(self.port, timeout_s=self.launch.router.start_timeout_s,
                                    config_json5=self.router_json5, probe_json5=self.probe_json5,
                                    recorder_zids=self.recorder_zids)
        self.router.__enter__()
        where = f"tcp/127.0.0.1:{self.port}" if self.router_json5 is None else \
            ", ".join(json.loads(self.router_json5)["listen"]["endpoints"])
        self.on_event("router", "running", where)

    def _poll_router(self) -> None:
        """A router that died is restarted on its port (the launch's restart policy and budget);
        CatavsError when the budget is spent."""
        if self.router is None or self.router.process.is_alive():
            return
        code = self.router.process.exitcode
        self.router.stop()  # reap
        p = self.launch.restart
        if p.policy == "no" or self.router_restarts >= p.max_restarts:
            self.router = None
            self.on_event("router", "failed", f"code {code}")
            raise CatavsError(f"the Zenoh router on port {self.port} died (code {code}) and its restart budget "
                              f"({p.max_restarts}) is spent")
        self.router_restarts += 1
        self.on_event("router", "exited", f"code {code}; restarting (restart {self.router_restarts})")
        self._start_router()
        self.on_event("router", "restarted", f"restart {self.router_restarts}")

    def _spawn(self, proc: _Proc) -> None:
        out = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{proc.name}.log", "ab")  # noqa: SIM115 (kept by the child)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        logged = out is not subprocess.DEVNULL
        proc.popen = subprocess.Popen(self.command(proc), stdout=out, stderr=subprocess.STDOUT if logged else None,
                                      env=env, process_group=0, preexec_fn=die_with_parent)
        if logged:
            out.close()  # the child has its own copy
        proc.state, proc.restart_at = "running", None
        self.on_event(proc.name, "running", f"pid {proc.popen.pid}")

    def poll(self) -> None:
        """Supervise once: notice exits (the router's too), restart per policy when the backoff has
        passed."""
        self._poll_router()
        now = time.monotonic()
        for proc in self.procs:
            if proc.state == "running" and proc.popen.poll() is not None:
                code = proc.popen.returncode
                proc.exit_codes.append(code)
                p = proc.policy
                again = p.policy == "always" or (p.policy == "on-failure" and code != 0)
                if again and proc.restarts < p.max_restarts:
                    delay = min(p.backoff_s * 2 ** proc.restarts, p.backoff_max_s)
                    proc.state, proc.restart_at = "backoff", now + delay
                    self.on_event(proc.name, "exited", f"code {code}; restarting in {delay:.2f} s")
                else:
                    proc.state = "exited" if code == 0 else "failed"
                    self.on_event(proc.name, proc.state, f"code {code}")
            elif proc.state == "backoff" and now >= proc.restart_at:
                proc.restarts += 1
                self._spawn(proc)
                self.on_event(proc.name, "restarted", f"restart {proc.restarts}")

    def states(self) -> dict[str, str]:
        return {name: p.state for p in self.procs for name in p.names}

    def pid(self, name: str) -> int | None:
        for p in self.procs:
            if name in (p.name, *p.names) and p.popen is not None and p.state == "running":
                return p.popen.pid
        return None

    def stop(self, timeout_s: float = 15.0) -> None:
        """Stop the services in reverse data order, one stage at a time (the simulator first, the
        recorder last): SIGTERM, wait, SIGKILL what is left; then the router. Idempotent."""
        ranks = sorted({p.rank for p in self.procs})
        for rank in ranks:
            group = [p for p in self.procs if p.rank == rank]
            for p in group:
                if p.popen is not None and p.popen.poll() is None:
                    p.popen.send_signal(signal.SIGTERM)
            for p in group:
                if p.popen is None:
                    continue
                try:
                    p.popen.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    p.popen.kill()
                    p.popen.wait()
                    self.on_event(p.name, "killed", f"no exit {timeout_s:g} s after SIGTERM")
                if p.state in ("running", "backoff"):
                    p.state = "stopped"
                    self.on_event(p.name, "stopped", f"code {p.popen.returncode}")
        if self.router is not None:
            self.router.__exit__(None, None, None)
            self.router = None
            self.on_event("router", "stopped", "")


class Shutdown(KeyboardInterrupt):
    """SIGTERM, SIGHUP or SIGINT reached a supervisor (:func:`shutdown_signals`)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextmanager
def shutdown_signals() -> Iterator[None]:
    """Within the block (main thread only), the first SIGTERM, SIGHUP or SIGINT raises
    :class:`Shutdown` (a KeyboardInterrupt, so ``with Launch(...)`` blocks stop their launch in
    order); later ones are ignored so that the stop is not cut short. Handlers are restored on
    exit."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum, _frame):
        if not fired:
            fired.append(signum)
            raise Shutdown(signum)

    sigs = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
    previous = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


LAUNCH_DIR = Path(__file__).resolve().parent.parent / "launch"


def builtin_launch_text(scenario: str) -> str:
    """The shipped launch file of built-in ``scenario`` (``catavs/launch/<scenario>.yaml``)."""
    head = (f"# Launch of the built-in scenario {scenario}: catavs up catavs/launch/{scenario}.yaml --until-end\n"
            "# (regenerate: python -m catavs.runtime.launch)\n")
    data = default_launch(scenario).model_dump(mode="json")
    for entry in data["services"]:  # no process groups in the shipped files: the field left out
        if entry.get("process") is None:
            entry.pop("process", None)
    return head + yaml.safe_dump(data, sort_keys=False)


if __name__ == "__main__":  # regenerate the shipped launch files
    from catavs.scenario import builtin_names

    for _name in builtin_names():
        (LAUNCH_DIR / f"{_name}.yaml").write_text(builtin_launch_text(_name), encoding="utf-8")
