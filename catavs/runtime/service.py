"""A minimal service framework: a service object, and a thin Zenoh wrapper that decodes, calls
it and publishes.

Wire format: :mod:`catavs.runtime.wire` (JSON messages, the schema named in the Zenoh encoding;
images as a JSON header plus raw bytes).

A :class:`Service` names its ``inputs`` [(key expression, message class or classes)] and
``outputs`` (keys), and implements ``handle(key, message) -> [(key, message), ...]``. Optional
hooks: ``on_start()`` (outputs once everything is subscribed and the services named in
``wait_for`` are alive), ``tick()`` every ``tick_period_s`` on a fixed-rate schedule (sources,
real-time clocks, watchdogs; a tick that overruns skips the deadlines it missed, counted as
``ticks_late``), ``on_liveliness(name, alive)`` for the services named in ``watch`` (their liveliness
token appeared or went: the service stopped, or the link to its host is down), ``on_stop()``.
:class:`StepService` builds one from a pure ``step(key, message, state, config) -> (outputs,
state)``.

:func:`run_service` connects a client session, subscribes to each input through a FIFO channel
drained by its own thread (never work in a Zenoh callback; one subscription keeps the order of
the samples it matches, so a service that needs two streams in order subscribes to both with one
key expression), declares the liveliness token ``catavs/@live/<name>`` once subscribed, and
publishes outputs through declared publishers with BLOCK congestion control. Calls into the
service (handle, hooks) are serialised by one lock.

A sample that does not decode is dropped, counted by reason and logged (one line; the first 10 of a
reason, then every 1000th): ``bad_json`` (not JSON/UTF-8), ``bad_binary`` (a binary payload
shorter than its header says), ``wrong_schema`` (the encoding names another schema or version, or
none), ``extra_field``, ``not_finite`` (NaN/inf), ``invalid`` (any other validation failure:
missing fields, wrong sizes, out of range), ``too_deep`` (JSON nested past the recursion limit),
``too_large`` (over :func:`payload_limit`, or an image larger than the camera), ``bad_utf8``
(a lone surrogate in a string), ``decoder_error`` (anything else a decoder raised). A receive
or liveliness thread that dies anyway makes :func:`run_service` raise (the process exits
non-zero and its supervisor restarts it): a live token means "processing".
An exception in ``handle`` counts as ``handler_error``; the service keeps running. Every
``status_period_s`` it publishes a :class:`~catavs.schemas.runtime.ServiceStatus` (counters ``received``, ``published``,
``published:<key>``, ``dropped`` and ``dropped.<reason>``) on ``catavs/@control/status/<name>``,
and a last one with state "stopped", with the figures of ``Service.figures()`` (e.g. the driver's
frame-to-command latency, the tracker's kernel compile time).

Shared memory: a binary message (an image, :mod:`catavs.runtime.wire`) of at least
``SHM_MIN_BYTES`` is put from a Zenoh shared-memory pool (:class:`catavs.runtime.shm.ShmPayloads`,
``SHM_POOL_BYTES``) unless the service sets ``shared_memory = False``: subscribers on the same
host receive it through shared memory, others (the two-host link) over the network as before.
When the pool is full (subscribers still hold its buffers) or shared memory is unavailable, the
message goes as plain bytes (counted: ``shm_fallback``).

Ignored keys: a sample on a key listed in ``Service.ignored`` (exact keys a subscription's key
expression matches but the service has no use for, e.g. the controller's features on the
simulator's ``controller/*``) is counted (``received``, ``ignored``, ``ignored:<key>``) and neither
copied nor decoded: decoding a message only to throw it away cost ~0.1-0.2 ms on the simulator's
lock-step path, between the controller's command and its status.

Hop trace (measurement, off by default): with the environment variable ``CATAVS_HOP_TRACE`` set to
a directory when :func:`run_service` starts, the service records, per sample it handles, when
``recv`` returned it, when it was decoded, handled and its outputs published, and per output when
encoding and ``put`` began and ended (``time.perf_counter_ns``: CLOCK_MONOTONIC, one clock for every
process of a host), and writes them to ``<dir>/<service>.json`` when it stops
(:class:`HopTrace`; :func:`catavs.bench.hops.hop_table` matches puts to receipts: ``catavs bench
loop --hop-trace``). Off, it costs nothing per message.

Process groups (:mod:`catavs.runtime.compose`): ``run_service(..., runner=...)`` runs a member of a
group on the group's session; its runner hands each output to the members that take it first
(``handed:<key>`` at the consumer), then puts it unless no subscriber outside the group matches
(``unmatched:<key>``); its subscriptions and publishers are REMOTE-only, so a handed message never
arrives twice.

Newest wins: a sample on a key listed in ``Service.newest_only`` (exact keys, e.g. the tracker's
camera image) is skipped when a newer sample on the same key is already waiting in the
subscription's channel (the receiving thread drains the backlog before each sample it handles):
a stage that cannot keep up takes the newest frame, never a queue of old ones. Skipped samples
are counted as ``superseded`` and ``superseded:<key>``; the other samples of the backlog (e.g.
the FrameInfo of each frame) are still handled in order.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from catavs.errors import CatavsError
from catavs.schemas.base import Message
from catavs.schemas.runtime import ServiceStatus

from .config import ROOT, live_key, loopback, status_key, zenoh_config
from .wire import DecodeError, by_schema_tag, decode, decode_any, encode, parse_encoding, schema_tag

__all__ = ["HOP_TRACE_ENV", "DecodeError", "HopTrace", "Service", "StepService", "decode", "decode_any", "encode",
           "parse_encoding", "run_service", "schema_tag", "wait_alive"]

log = logging.getLogger(__name__)
Output = tuple[str, Message]
#: Binary payloads this large or larger go through shared memory (module doc).
SHM_MIN_BYTES = 64 * 1024
#: Size of each service's shared-memory pool (~200 VGA mono frames).
SHM_POOL_BYTES = 64 * 1024 * 1024


#: The environment variable naming the hop trace's directory (module doc).
HOP_TRACE_ENV = "CATAVS_HOP_TRACE"


class HopTrace:
    """A service's hop trace (module doc): rows ``["recv", key, stamp_ns, phase, t_recv, t_decoded,
    t_handled, t_published]`` and ``["put", key, stamp_ns, phase, t_encode, t_put, t_put_done]``
    (times: ``time.perf_counter_ns``; a message is named by its key, ``timestamp`` in ns and
    ``phase``, "" when it has none), written as JSON to ``path`` by :meth:`write`. At most
    ``MAX_ROWS`` rows (a measurement of a bench run, not a log: later rows are counted in
    ``truncated``). A sample drained into a newest-wins backlog is stamped when taken from it.
    ``t_handled`` is when ``handle`` returned: a handler that yields its outputs (the simulator's
    View first) makes the rest while they are put, so that work counts in the publish stretch."""

    MAX_ROWS = 500_000

    def __init__(self, path) -> None:
        self.path, self.rows, self.truncated = path, [], 0

    @staticmethod
    def _id(message: Message) -> tuple[int | None, str]:
        stamp = getattr(message, "timestamp", None)
        return (stamp.to_ns() if stamp is not None else None,
                str(getattr(message, "phase", "")) if "phase" in type(message).model_fields else "")

    def _add(self, row: list) -> None:
        if len(self.rows) < self.MAX_ROWS:
            self.rows.append(row)
        else:
            self.truncated += 1

    def received(self, key: str, message: Message, *times: int) -> None:
        self._add(["recv", key, *self._id(message), *times])

    def put(self, key: str, message: Message, *times: int) -> None:
        self._add(["put", key, *self._id(message), *times])

    def write(self) -> None:
        import json

        with open(self.path, "w", encoding="utf-8") as f:
            json.dump(self.rows, f)
        if self.truncated:
            log.warning("hop trace %s: %d rows past the first %d not kept", self.path, self.truncated, self.MAX_ROWS)


class Service:
    """A service: ``name``, ``inputs`` [(key expression, class or tuple of classes)], ``outputs``
    [key], :meth:`handle`, and optional hooks (module docstring). A service sets ``done = True``
    to ask :func:`run_service` to stop."""

    name: str = ""
    inputs: Sequence[tuple[str, Any]] = ()
    outputs: Sequence[str] = ()
    wait_for: Sequence[str] = ()
    watch: Sequence[str] = ()
    tick_period_s: float | None = None
    newest_only: Sequence[str] = ()
    ignored: Sequence[str] = ()
    shared_memory: bool = True
    done: bool = False

    def handle(self, key: str, message: Message) -> list[Output]:
        """Messages to publish in answer to ``message`` received on ``key``."""
        raise NotImplementedError

    def on_start(self) -> list[Output]:
        return []

    def tick(self) -> list[Output]:
        return []

    def on_stop(self) -> list[Output]:
        return []

    def on_liveliness(self, name: str, alive: bool) -> list[Output]:
        return []

    def figures(self) -> dict[str, float]:
        """Measured figures to report in the service's status (none by default)."""
        return {}

    def supersedable(self, key: str, sample) -> bool:
        """Whether ``sample`` (a Zenoh sample on a ``newest_only`` key) may give way to a newer one
        waiting (default: always; the camera keeps every teach View)."""
        return True


class StepService(Service):
    """A service made of a pure ``step(key, message, state, config) -> (outputs, state)``."""

    def __init__(self, name: str, inputs: Sequence[tuple[str, Any]],
                 step: Callable[[str, Message, Any, Any], tuple[list[Output], Any]],
                 state: Any = None, config: Any = None, outputs: Sequence[str] = ()) -> None:
        self.name, self.inputs, self.outputs = name, list(inputs), list(outputs)
        self.step, self.state, self.config = step, state, config

    def handle(self, key: str, message: Message) -> list[Output]:
        outputs, self.state = self.step(key, message, self.state, self.config)
        return list(outputs)


MAX_JSON_BYTES = 4 * 1024 * 1024
MAX_BINARY_BYTES = 64 * 1024 * 1024


def payload_limit(cls: type[Message]) -> int:
    """The largest payload a subscription to ``cls`` decodes (bytes): the class's
    ``MAX_PAYLOAD_BYTES`` if it sets one, else 64 MB for images (binary form), 4 MB for the rest;
    a larger sample is dropped as ``too_large`` before decoding."""
    own = getattr(cls, "MAX_PAYLOAD_BYTES", None)
    if own is not None:
        return int(own)
    return MAX_BINARY_BYTES if getattr(cls, "BINARY_FIELD", None) else MAX_JSON_BYTES


def _classes(spec: Any) -> tuple[type[Message], ...]:
    return tuple(spec) if isinstance(spec, (tuple, list)) else (spec,)


class _Runner:
    """The wiring of one running service (see :func:`run_service`)."""

    trace: HopTrace | None = None  # the hop trace, when asked for (module doc)
    group = None  # a catavs.runtime.compose.Group when composed (set by __init__)

    def __init__(self, service: Service, session: zenoh.Session, group=None) -> None:
        self.service, self.session = service, session
        self.group = group  # a catavs.runtime.compose.Group: hand-offs within one process (that module's doc)
        self.counters: Counter[str] = Counter(received=0, published=0, dropped=0)
        self.lock = threading.Lock()
        self.publishers: dict[str, zenoh.Publisher] = {}
        for key in service.outputs:
            self.publisher(key)
        self.status_pub = session.declare_publisher(status_key(service.name))
        self._shm = None  # the shared-memory pool, made on the first large binary output (False: unavailable)
        trace_dir = os.environ.get(HOP_TRACE_ENV)
        self.trace = HopTrace(os.path.join(trace_dir, f"{service.name}.json")) if trace_dir else None
        self.fatal: str | None = None  # why a receive or liveliness thread died (see guarded)

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self.publishers.get(key)
        if pub is None:
            where = {} if self.group is None else {"allowed_destination": zenoh.Locality.REMOTE}  # group: handed
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 express=True, **where)  # no batching: each hop ships at once
            self.publishers[key] = pub
        return pub

    def drop(self, key: str, reason: str, detail: str) -> None:
        self.counters["dropped"] += 1
        self.counters[f"dropped.{reason}"] += 1
        n = self.counters[f"dropped.{reason}"]
        if n <= 10 or n % 1000 == 0:
            log.warning("%s: dropped a message on %s (%s, %d so far): %s",
                        self.service.name, key, reason, n, detail)

    def publish(self, outputs: list[Output]) -> None:
        trace = self.trace
        for out_key, out in outputs:
            if self.group is not None:  # composed (catavs.runtime.compose): hand-off first, then put if matched
                if out_key in self.service.outputs:  # declared: the group's cycle check covers it
                    self.group.hand_off(self, out_key, out)
                else:  # undeclared: never handed (it could lead back to a member on this chain), only put
                    self.counters["undeclared"] += 1
                    self.counters[f"undeclared:{out_key}"] += 1
                if not self.publisher(out_key).matching_status.matching:
                    self.counters["published"] += 1
                    self.counters[f"published:{out_key}"] += 1
                    self.counters["unmatched"] += 1
                    self.counters[f"unmatched:{out_key}"] += 1
                    continue
            if trace is not None:
                t_encode = time.perf_counter_ns()
            payload, encoding = encode(out)
            if len(payload) >= SHM_MIN_BYTES and self.service.shared_memory and getattr(out, "BINARY_FIELD", None):
                payload = self.shm_payload(payload)
            if trace is not None:
                t_put = time.perf_counter_ns()
            self.publisher(out_key).put(payload, encoding=encoding)
            if trace is not None:
                trace.put(out_key, out, t_encode, t_put, time.perf_counter_ns())
            self.counters["published"] += 1
            self.counters[f"published:{out_key}"] += 1

    def shm_payload(self, payload: bytes):
        """``payload`` in the shared-memory pool, or itself when that fails (module doc)."""
        if self._shm is None:
            from .shm import ShmPayloads

            try:
                self._shm = ShmPayloads(SHM_POOL_BYTES, block=False)
            except (zenoh.ZError, OSError) as exc:
                log.warning("%s: no shared memory (%s): images go as bytes", self.service.name, exc)
                self._shm = False
        if self._shm is not False:
            try:
                return self._shm.payload(payload)
            except zenoh.ZError:
                pass
        self.counters["shm_fallback"] += 1
        return payload

    def call(self, hook: Callable[[], list[Output]], what: str) -> None:
        with self.lock:
            try:
                outputs = hook()
            except CatavsError:
                raise
            except Exception as exc:  # a bug in a hook must not stop the service
                self.drop(what, "handler_error", f"{type(exc).__name__}: {exc}")
                return
            self.publish(outputs)

    def receive(self, handler, classes: tuple[type[Message], ...]) -> None:
        limit = max(payload_limit(c) for c in classes)
        classes = by_schema_tag(classes)
        newest, backlog = set(self.service.newest_only), []
        ignored = frozenset(self.service.ignored)
        trace = self.trace
        while True:
            if backlog:
                sample = backlog.pop(0)
            else:
                try:
                    sample = handler.recv()
                except zenoh.ZError:  # the subscriber was undeclared: stop
                    return
            if trace is not None:
                t_recv = time.perf_counter_ns()
            key = str(sample.key_expr)
            if key in ignored:  # no use for it (module doc): counted, not decoded
                with self.lock:
                    self.counters["received"] += 1
                    self.counters["ignored"] += 1
                    self.counters[f"ignored:{key}"] += 1
                continue
            if key in newest:  # newest wins (module doc): drain what is waiting
                try:
                    while (more := handler.try_recv()) is not None:
                        backlog.append(more)
                except zenoh.ZError:  # undeclared meanwhile: handle what was drained, then stop
                    pass
                # superseded unless the service keeps this one (Service.supersedable: the camera's
                # teach Views and phase-first Views, the tracker's teach images)
                if any(str(s.key_expr) == key for s in backlog) and self._supersedable(key, sample):
                    with self.lock:
                        self.counters["received"] += 1
                        self.counters["superseded"] += 1
                        self.counters[f"superseded:{key}"] += 1
                    continue
            with self.lock:
                self.counters["received"] += 1
                payload = sample.payload.to_bytes()
                if len(payload) > limit:
                    self.drop(key, "too_large", f"{len(payload)} bytes, more than the {limit} this input takes")
                    continue
                try:
                    message = decode_any(payload, str(sample.encoding), classes)
                except DecodeError as exc:
                    self.drop(key, exc.reason, exc.detail)
                    continue
                except Exception as exc:  # noqa: BLE001  (a decoder must never kill the receive thread)
                    self.drop(key, "decoder_error", f"{type(exc).__name__}: {exc}")
                    continue
                self.dispatch(key, message, t_recv if trace is not None else 0)

    def _supersedable(self, key: str, sample) -> bool:
        """``Service.supersedable``; one that raises keeps the sample (counted ``handler_error``):
        a hook's bug must not kill the receive thread."""
        try:
            return bool(self.service.supersedable(key, sample))
        except Exception as exc:  # noqa: BLE001
            with self.lock:
                self.drop("supersedable", "handler_error", f"{type(exc).__name__}: {exc}")
            return False

    def dispatch(self, key: str, message: Message, t_in: int = 0) -> None:
        """``handle`` a decoded (or handed) ``message`` and publish its outputs, under ``lock`` (held
        by the caller); an exception counts ``handler_error`` (``too_large`` for an image too large)
        and the service keeps running. ``t_in``: when the message came in (hop trace)."""
        trace = self.trace
        try:
            t_decoded = time.perf_counter_ns() if trace is not None else 0
            outputs = self.service.handle(key, message)
            if trace is not None:
                t_handled = time.perf_counter_ns()
            self.publish(outputs)
            if trace is not None:
                trace.received(key, message, t_in or t_decoded, t_decoded, t_handled, time.perf_counter_ns())
        except Exception as exc:  # a bug in handle must not stop the service
            reason = "too_large" if type(exc).__name__ == "ImageTooLarge" else "handler_error"
            self.drop(key, reason, f"{type(exc).__name__}: {exc}")

    def guarded(self, target: Callable[..., None], *args) -> None:
        """Run a receive or liveliness thread's ``target``; if it dies (anything it raises), record
        why in ``fatal``: :func:`run_service` then stops with an error, so the process exits non-zero
        and its supervisor restarts it (a live token over a dead thread would say "running" while
        nothing is processed)."""
        try:
            target(*args)
        except BaseException as exc:  # noqa: BLE001  (reported to the main thread, which raises)
            self.fatal = f"{threading.current_thread().name} died: {type(exc).__name__}: {exc}"
            log.error("%s: %s", self.service.name, self.fatal)

    def liveliness(self, handler) -> None:
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:  # the subscriber was undeclared: stop
                return
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            if name in self.service.watch:
                alive = sample.kind == zenoh.SampleKind.PUT
                self.call(lambda n=name, a=alive: self.service.on_liveliness(n, a), "on_liveliness")

    def publish_status(self, state: str) -> None:
        with self.lock:
            counters = dict(self.counters)
            try:
                figures = {k: float(v) for k, v in self.service.figures().items() if math.isfinite(v)}
            except Exception as exc:  # a bug in a hook must not stop the service
                self.drop("figures", "handler_error", f"{type(exc).__name__}: {exc}")
                figures = {}
        payload, encoding = encode(ServiceStatus(name=self.service.name, counters=counters, state=state,
                                                 figures=figures))
        self.status_pub.put(payload, encoding=encoding)


def wait_alive(session: zenoh.Session, names: Sequence[str], stop_event, timeout_s: float = 60.0) -> None:
    """Return once every service in ``names`` holds its liveliness token; CatavsError after
    ``timeout_s`` naming the missing ones (or at once if ``stop_event`` is set)."""
    deadline = time.monotonic() + timeout_s
    missing = set(names)
    while missing:
        alive = set()
        for reply in session.liveliness().get(f"{ROOT}/@live/*", timeout=1.0):
            if reply.ok is not None:
                alive.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        missing = set(names) - alive
        if not missing:
            return
        if time.monotonic() > deadline or stop_event.is_set():
            raise CatavsError(f"services not alive after {timeout_s:g} s: {', '.join(sorted(missing))}")
        stop_event.wait(0.05)  # poll interval of a deadline-bounded wait


def _next_deadline(deadline: float, period_s: float, now: float, counters: Counter) -> float:
    """The next tick's time on a fixed-rate schedule (ticks at ``deadline + k period_s``, so the
    rate does not drift by the tick's own duration). A tick that ran past one or more later
    deadlines skips them: each skipped tick is counted as ``ticks_late`` (the service could not
    hold its rate), never run in a burst to catch up."""
    nxt = deadline + period_s
    if now > nxt:
        missed = int((now - nxt) // period_s) + 1
        counters["ticks_late"] += missed
        nxt += missed * period_s
    return nxt


def run_service(service: Service, connect_port: int, stop_event, namespace: str | None = None,
                *, status_period_s: float = 1.0, fifo_capacity: int = 256,
                wait_timeout_s: float = 60.0, config: zenoh.Config | None = None,
                runner: _Runner | None = None) -> dict[str, int]:
    """Run ``service`` on the router at ``tcp/127.0.0.1:<connect_port>`` until ``stop_event`` is
    set (or the service sets ``done``); returns the final counters. ``namespace`` prefixes every
    key (Zenoh session namespace). ``config`` replaces the client config (a deployment's: user
    and password; see :mod:`catavs.deploy.zenoh_configs`). ``runner``: the service's runner in a
    process group, on the group's session (:func:`catavs.runtime.compose.run_group`; its
    subscriptions take only samples from outside the group)."""
    if not service.name or not (service.inputs or service.tick_period_s):
        raise ValueError("a service needs a name and at least one input or a tick period")
    if config is None and runner is None:
        config = zenoh_config("client", connect=[loopback(connect_port)], namespace=namespace)
    from contextlib import nullcontext

    with zenoh.open(config) if runner is None else nullcontext(runner.session) as session:
        runner = _Runner(service, session) if runner is None else runner
        origin = {} if runner.group is None else {"allowed_origin": zenoh.Locality.REMOTE}  # handed, not twice
        subs = [session.declare_subscriber(key, zenoh.handlers.FifoChannel(fifo_capacity), **origin)
                for key, _ in service.inputs]
        threads = [threading.Thread(target=runner.guarded, args=(runner.receive, sub.handler, _classes(spec)),
                                    daemon=True,
                                    name=f"{service.name}-recv-{i}")
                   for i, (sub, (_, spec)) in enumerate(zip(subs, service.inputs, strict=True))]
        if service.watch:
            live_sub = session.liveliness().declare_subscriber(f"{ROOT}/@live/*", zenoh.handlers.FifoChannel(64),
                                                              history=True)
            subs.append(live_sub)
            threads.append(threading.Thread(target=runner.guarded, args=(runner.liveliness, live_sub.handler),
                                            daemon=True,
                                            name=f"{service.name}-live"))
        for thread in threads:
            thread.start()
        token = session.liveliness().declare_token(live_key(service.name))
        try:
            runner.publish_status("waiting" if service.wait_for else "running")
            if service.wait_for:
                wait_alive(session, service.wait_for, stop_event, wait_timeout_s)
            runner.call(service.on_start, "on_start")
            runner.publish_status("running")
            period = service.tick_period_s
            next_status = time.monotonic() + status_period_s
            next_tick = time.monotonic()
            while not stop_event.is_set() and not service.done:
                if runner.fatal is not None:
                    raise CatavsError(f"service {service.name}: {runner.fatal}")
                now = time.monotonic()
                if period is not None and now >= next_tick:
                    runner.call(service.tick, "tick")
                    next_tick = _next_deadline(next_tick, period, time.monotonic(), runner.counters)
                if now >= next_status:
                    runner.publish_status("running")
                    next_status = now + status_period_s
                wake = next_status if period is None else min(next_tick, next_status)
                stop_event.wait(max(0.0, wake - time.monotonic()) or 0.001)
        finally:
            token.undeclare()
            for sub in subs:
                sub.undeclare()
            for thread in threads:
                thread.join()
            runner.call(service.on_stop, "on_stop")
            runner.publish_status("stopped")
            if runner.trace is not None:
                try:
                    runner.trace.write()
                except OSError as exc:  # a measurement aid: never fails the service
                    log.warning("%s: hop trace not written: %s", service.name, exc)
    return dict(runner.counters)
