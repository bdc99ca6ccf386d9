"""Run a launch to the end of its run: start it, follow the controller's progress, wait for the
simulator's RunEnd, stop every service cleanly, and collect each service's final counters (its
last ServiceStatus, state "stopped")."""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from catavs.errors import CatavsError
from catavs.recording import pipeline_keys
from catavs.schemas import ControllerStatus, RunEnd, ServiceStatus

from .config import ROOT, loopback, zenoh_config
from .launch import Launch, LaunchFile
from .wire import DecodeError, decode

__all__ = ["DistributedRun", "realtime_launch", "run_launch"]

log = logging.getLogger(__name__)


@dataclass
class DistributedRun:
    end: RunEnd | None
    statuses: dict[str, ServiceStatus] = field(default_factory=dict)
    events: list[tuple[float, str, str, str]] = field(default_factory=list)
    port: int = 0
    undecodable: int = 0  # samples on the watched keys that did not decode (logged)

    def _per_topic(self, prefix: str) -> dict[str, int]:
        out: dict[str, int] = {}
        for st in self.statuses.values():
            for k, v in st.counters.items():
                if k.startswith(prefix):
                    out[k[len(prefix):]] = out.get(k[len(prefix):], 0) + v
        return out

    def published(self) -> dict[str, int]:
        """Messages published per topic, summed over the services (their final counters)."""
        return self._per_topic("published:")

    def recorded(self) -> dict[str, int]:
        """Messages the recorder(s) wrote per topic."""
        return self._per_topic("topic:")


def run_launch(launch: LaunchFile, robot: str, *, timeout_s: float = 900.0,
               progress: Callable[[int, float], None] | None = None,
               on_event: Callable[[str, str, str], None] | None = None,
               during: Callable[[Launch, int], None] | None = None, log_dir=None,
               launch_options: dict | None = None, session_json5: str | None = None,
               console: Callable[[str], None] | None = None) -> DistributedRun:
    """Start ``launch``, wait for ``catavs/<robot>/sim/end`` (CatavsError after ``timeout_s`` or
    when a service fails for good), stop it; ``progress(step, error)`` per controller status;
    ``during(launch, step)`` after each (fault injection in tests). ``launch_options`` go to
    :class:`Launch` and ``session_json5`` is the watching session's config (a deployment's host).
    ``console(line)`` hears the loop's load and the robot's watchdog (:mod:`catavs.runtime.overload`)."""
    keys = pipeline_keys(robot)
    events: list = []

    def event(name: str, state: str, detail: str) -> None:
        events.append((time.monotonic(), name, state, detail))
        if on_event is not None:
            on_event(name, state, detail)

    inbox: queue.Queue = queue.Queue()
    run = DistributedRun(None, events=events)
    with Launch(launch, event, log_dir=log_dir, **(launch_options or {})) as lx:
        run.port = lx.port
        config = zenoh_config("client", connect=[loopback(lx.port)], namespace=launch.namespace) \
            if session_json5 is None else zenoh.Config.from_json5(session_json5)
        with zenoh.open(config) as session:
            subs = [session.declare_subscriber(k, lambda s, k=k: inbox.put((k, s.payload.to_bytes(), str(s.encoding))))
                    for k in (keys.end, keys.controller_status, f"{ROOT}/@control/status/*")]
            watch = None
            if console is not None:
                from .overload import ConsoleWatch

                watch = ConsoleWatch(session, keys.watchdog, console, realtime=realtime_launch(launch))
            deadline = time.monotonic() + timeout_s
            try:
                while run.end is None:
                    lx.poll()
                    failed = [n for n, s in lx.states().items() if s == "failed"]
                    if failed:
                        raise CatavsError(f"service {', '.join(failed)} failed (see the launch's logs)")
                    if time.monotonic() > deadline:
                        raise CatavsError(f"the run did not end within {timeout_s:g} s")
                    try:
                        key, payload, enc = inbox.get(timeout=0.1)
                    except queue.Empty:
                        continue
                    _take(run, key, payload, enc, keys, progress, during, lx)
            finally:
                lx.stop()
                t_end = time.monotonic() + 2.0
                while time.monotonic() < t_end:  # the "stopped" statuses already sent
                    try:
                        key, payload, enc = inbox.get(timeout=0.1)
                    except queue.Empty:
                        if all(s.state == "stopped" for s in run.statuses.values()) and run.statuses:
                            break
                        continue
                    _take(run, key, payload, enc, keys, None, None, lx)
                for sub in subs:
                    sub.undeclare()
                if watch is not None:
                    watch.close()
    return run


def realtime_launch(launch: LaunchFile) -> bool:
    """Whether ``launch``'s driver (its simulator) runs in real time."""
    return any(e.service == "simulator" and launch.params_of(e).get("mode") == "realtime" for e in launch.services)


def _take(run, key, payload, enc, keys, progress, during, lx) -> None:
    try:
        if key == keys.end:
            run.end = decode(payload, enc, RunEnd)
        elif key == keys.controller_status:
            st = decode(payload, enc, ControllerStatus)
            if st.phase == "run" and progress is not None:
                progress(st.step, st.error_norm)
            if during is not None:
                during(lx, st.step)
        else:
            st = decode(payload, enc, ServiceStatus)
            prev = run.statuses.get(st.name)
            if prev is None or prev.state != "stopped" or st.state == "stopped":
                run.statuses[st.name] = st
    except DecodeError as exc:
        run.undecodable += 1
        if run.undecodable <= 10:
            log.warning("run: a sample on %s does not decode: %s", key, exc)
