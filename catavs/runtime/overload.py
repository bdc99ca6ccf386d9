"""What a supervisor's console says about the loop (issue 12, item 10): "overloaded: N frames
dropped, latency X ms" when the loop cannot keep up, and why the robot is stopped.

Before, a deployment starved of CPU showed only "running" while its frames were dropped or went
stale and the robot stood still; the reason was in ``simulator.log`` alone. The figures exist
already: every service's :class:`~catavs.schemas.runtime.ServiceStatus` counts the frames it
skipped for newer ones (``superseded``, newest-wins subscriptions, :mod:`catavs.runtime.service`),
and the driver's status gives the frame-to-command latency (figures ``frame_to_command_ms_p50``
and ``_p99``, ms, over its last 2000 commands); the driver's
:class:`~catavs.schemas.Watchdog` says when and why it stopped the robot.

:class:`LoopMonitor` is the pure part: fed statuses and watchdog messages with the time they were
seen (``now_s``, seconds on any monotonic clock), it returns the console lines to print:

- ``overloaded: N frames dropped, latency X ms (frame->command p99; p50 Y ms), M in the last T s``
  when frames were dropped since the last report, or (real-time runs only) the latency p99 of a
  running driver's status received since the last report is above ``latency_limit_ms`` (default
  200 ms: the driver's default command timeout, beyond which a command arrives stale); at most
  one such line per ``period_s`` (default 5 s). ``N`` is the total
  of frames dropped so far (every service's ``superseded``), ``X`` the driver's p99.
- ``keeping up again: no frame dropped for T s, latency X ms`` after an overloaded report, once a
  period passed without drops and (real time) with fresh latency figures under the limit. A
  stopped driver's figures are stale: they neither report overload nor calm.
- ``robot stopped at step S: <reason>`` / ``robot moving again at step S: <reason>`` at each change
  of the driver's watchdog (``<reason>`` is the driver's: "no command for 480 ms (timeout 200 ms)",
  "controller-arm lost (it stopped, or the link is down)", "shutdown", ...).

A service that restarted starts its counters again from zero: drops are summed per service from
the increases seen (a counter that goes down restarts from there), never lost nor counted twice.

:class:`ConsoleWatch` runs one on a Zenoh session (its subscribers only enqueue; its own thread
decodes, feeds the monitor and calls ``say(line)``); ``catavs up`` and ``catavs deploy`` print
its lines on stderr.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

from catavs.schemas import Watchdog
from catavs.schemas.runtime import ServiceStatus

from .config import ROOT
from .wire import decode

__all__ = ["ConsoleWatch", "LoopMonitor", "console_watch"]

log = logging.getLogger(__name__)

DROP_COUNTER = "superseded"
P50, P99 = "frame_to_command_ms_p50", "frame_to_command_ms_p99"


class LoopMonitor:
    """Console lines about the loop's load and the robot's watchdog (module docstring)."""

    def __init__(self, *, realtime: bool = True, latency_limit_ms: float = 200.0, period_s: float = 5.0) -> None:
        self.realtime, self.latency_limit_ms, self.period_s = realtime, float(latency_limit_ms), float(period_s)
        self._last_count: dict[str, int] = {}  # service -> its superseded counter when last seen
        self.dropped = 0  # frames dropped so far, every service
        self._reported_dropped = 0
        self._last_report_s: float | None = None
        self._overloaded = False
        self._calm_since_s: float | None = None
        self.p50_ms: float | None = None
        self.p99_ms: float | None = None
        self._fresh = False  # a latency figure from a running driver arrived since the last report
        self.watchdog: str | None = None

    def status(self, st: ServiceStatus, now_s: float) -> list[str]:
        """Take a service's status; the lines to print now."""
        n = int(st.counters.get(DROP_COUNTER, 0))
        before = self._last_count.get(st.name)
        self.dropped += n - before if before is not None and n >= before else n
        self._last_count[st.name] = n
        if P99 in st.figures and st.state == "running":
            self.p99_ms, self.p50_ms = st.figures[P99], st.figures.get(P50)
            self._fresh = True
        return self.check(now_s)

    def watchdog_message(self, wd: Watchdog) -> list[str]:
        """Take the driver's watchdog message; the line to print (one per change of state)."""
        if wd.state == self.watchdog:
            return []
        self.watchdog = wd.state
        verb = "stopped" if wd.state == "stopped" else "moving again"
        return [f"robot {verb} at step {wd.step}: {wd.reason}"]

    def _slow(self) -> bool:
        """A fresh latency figure (from a running driver, since the last report) above the limit."""
        return self.realtime and self._fresh and self.p99_ms is not None and self.p99_ms > self.latency_limit_ms

    def _calm(self) -> bool:
        """Positive evidence of keeping up: (real time) a fresh latency figure under the limit."""
        return not self.realtime or (self._fresh and self.p99_ms is not None
                                     and self.p99_ms <= self.latency_limit_ms)

    def _latency(self) -> str:
        if self.p99_ms is None:
            return "latency unknown (no command timed yet)"
        p50 = f"; p50 {self.p50_ms:.0f} ms" if self.p50_ms is not None else ""
        return f"latency {self.p99_ms:.0f} ms (frame->command p99{p50})"

    def check(self, now_s: float) -> list[str]:
        """The lines due at ``now_s`` (also called when nothing arrived)."""
        new = self.dropped - self._reported_dropped
        if self._last_report_s is not None and now_s - self._last_report_s < self.period_s:
            return []
        if new > 0 or self._slow():
            since = "" if self._last_report_s is None else f", {new} in the last {now_s - self._last_report_s:.0f} s"
            self._reported_dropped, self._last_report_s = self.dropped, now_s
            self._overloaded, self._calm_since_s, self._fresh = True, None, False
            return [f"overloaded: {self.dropped} frames dropped, {self._latency()}{since}"]
        if self._overloaded and self._calm():
            if self._calm_since_s is None:
                self._calm_since_s = now_s
            elif now_s - self._calm_since_s >= self.period_s:
                self._overloaded = False
                return [f"keeping up again: no frame dropped for {now_s - self._calm_since_s:.0f} s, "
                        f"{self._latency()}"]
        return []


class ConsoleWatch:
    """A :class:`LoopMonitor` on ``session``: statuses on ``catavs/@control/status/*`` and the
    watchdog on ``watchdog_key``; ``say(line)`` for each line (from its own thread). A context
    manager; a sample that does not decode is counted (``undecodable``) and skipped."""

    def __init__(self, session, watchdog_key: str, say: Callable[[str], None], *, realtime: bool = True,
                 latency_limit_ms: float = 200.0, period_s: float = 5.0) -> None:
        self.monitor = LoopMonitor(realtime=realtime, latency_limit_ms=latency_limit_ms, period_s=period_s)
        self.say, self.undecodable = say, 0
        self._queue: queue.Queue = queue.Queue(10_000)
        self._stop = threading.Event()
        self._subs = [session.declare_subscriber(key, lambda s, kind=kind: self._take(kind, s))
                      for kind, key in (("status", f"{ROOT}/@control/status/*"), ("watchdog", watchdog_key))]
        self._thread = threading.Thread(target=self._run, name="console-watch", daemon=True)
        self._thread.start()

    def _take(self, kind: str, sample) -> None:  # a Zenoh callback: enqueue only
        try:
            self._queue.put_nowait((kind, sample.payload.to_bytes(), str(sample.encoding)))
        except queue.Full:
            pass  # the console is behind by 10,000 samples: statuses are periodic, the next one tells

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                kind, payload, encoding = self._queue.get(timeout=0.5)
            except queue.Empty:
                lines = self.monitor.check(time.monotonic())
            else:
                try:
                    if kind == "status":
                        lines = self.monitor.status(decode(payload, encoding, ServiceStatus), time.monotonic())
                    else:
                        lines = self.monitor.watchdog_message(decode(payload, encoding, Watchdog))
                except Exception as exc:  # noqa: BLE001  (a bad sample: counted, the console goes on)
                    self.undecodable += 1
                    if self.undecodable <= 10:
                        log.warning("console: a %s sample does not decode: %s: %s", kind, type(exc).__name__, exc)
                    continue
            for line in lines:
                self.say(line)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001  (the session may be closed already)
                pass

    def __enter__(self) -> ConsoleWatch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class console_watch:  # noqa: N801  (used as a context manager, like ``open``)
    """A :class:`ConsoleWatch` on its own session: the router at ``tcp/127.0.0.1:<port>`` (with
    ``namespace``), or the client config ``config_json5`` (a deployment's supervisor, an
    authenticated launch). For the supervisors that do not run :func:`~catavs.runtime.run.run_launch`."""

    def __init__(self, port: int, robot: str, say: Callable[[str], None], *, namespace: str | None = None,
                 config_json5: str | None = None, realtime: bool = True) -> None:
        self.args = (port, robot, say, namespace, config_json5, realtime)
        self.session = self.watch = None

    def __enter__(self) -> ConsoleWatch:
        import zenoh

        from catavs.recording import pipeline_keys

        from .config import loopback, zenoh_config

        port, robot, say, namespace, config_json5, realtime = self.args
        config = zenoh.Config.from_json5(config_json5) if config_json5 is not None else \
            zenoh_config("client", connect=[loopback(port)], namespace=namespace)
        self.session = zenoh.open(config)
        try:
            self.watch = ConsoleWatch(self.session, pipeline_keys(robot).watchdog, say, realtime=realtime)
        except BaseException:
            self.session.close()
            raise
        return self.watch

    def __exit__(self, *exc) -> None:
        try:
            if self.watch is not None:
                self.watch.close()
        finally:
            self.session.close()
