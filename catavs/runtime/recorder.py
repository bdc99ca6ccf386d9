"""The runtime recorder: every message under ``catavs/**`` into MCAP files.

The recorder knows nothing about message contents: it reads the schema name from the Zenoh
encoding (``application/json;<SCHEMA_NAME>/<VERSION>``, see :mod:`catavs.runtime.service`) and
stores the JSON Schema of that class from :data:`~catavs.schemas.runtime.MESSAGE_REGISTRY` with the
channel (schema encoding ``jsonschema``, message encoding ``json``). A sample whose schema is not in
the registry is written as it came, under a schema that has its claimed name (or ``""``) and no
definition (schema encoding ``""``), message encoding ``json`` for JSON and the Zenoh encoding
otherwise, and counted as ``unknown_schema``. Keys with an ``@`` chunk (control, status,
liveliness) are not matched by ``catavs/**`` and never recorded.

Images that travel in binary form (:mod:`catavs.runtime.wire`) are written as their JSON, with
standard base64 ``data``, so Foxglove shows them; replay sends them back in binary form.

Times are integer nanoseconds: ``log_time`` is the receive time on a monotonic-derived clock,
``wall time at the recorder's start + monotonic time elapsed since`` (taken in the Zenoh callback),
so a step of the wall clock neither reorders nor stretches a recording; the wall clock at the
start and at the end is kept in the file's ``catavs.recorder`` metadata record. ``publish_time`` is
the message's ``timestamp`` field when it has one (the clock of its producer), else the receive
time.

Samples arrive through a callback that only appends them to the recorder's own bounded queue
(``fifo_capacity`` messages, ``queue_bytes`` bytes). When it is full, by default the sender is
held (lossless, as a FIFO channel: lock-step runs, datasets); with ``drop_when_full`` (real
time: recording never slows the loop) the oldest queued sample is dropped and counted. A message
over ``max_message_bytes`` (64 MB) is dropped as ``too_large``. The queue is drained by the
recorder's own writer thread: nothing is written inside a Zenoh callback. A recorder that does not run at all
(SIGSTOP, a swapped-out process) cannot drain its socket either: the router then drops what it
cannot push to the recorder instead of blocking the producers, when the recorder has a fixed
Zenoh id (``zid``) and the router a QoS rule for it (:func:`recorder_qos_rule`, applied by the
launch supervisor to recorders with ``never_block``: deployments; lock-step runs and datasets
keep BLOCK end to end and lose nothing). Every gap is counted per topic: ``gap:<topic>`` = what
the producers say they published on that topic (their ServiceStatus counters ``published:<topic>``, which the
recorder follows on ``catavs/@control/status/*``) minus what was written, and at least what the
recorder itself dropped (queue full, disk full); exact once the producers stopped (a launch stops
the recorder last). Gaps are in the status, returned by :func:`run_recorder` (printed at the end
of ``catavs record``), and in the file's ``catavs.recorder`` metadata record.

Files are chunked and zstd-compressed and written through to the OS chunk by chunk, each chunk
fsynced; every ``flush_period_s`` (None: only when a chunk is full) the chunk in progress is
written too, so a crash loses at most one chunk or one period. A write that fails (disk full) is
logged once, in one line; the file stays readable up to its last complete chunk, the status
state says ``failed: <why>``, and what arrives after is counted (``lost``, ``gap:<topic>``).
Every ``status_period_s`` a :class:`~catavs.schemas.runtime.ServiceStatus` is published on
``catavs/@control/status/<name>`` (counters ``received``, ``written``, ``unknown_schema``,
``write_error``, ``queue_dropped``, ``lost``, ``topic:<topic>`` and ``gap:<topic>``). ``topics``
(key expressions) keeps only what matches one. With ``split_bytes``, files are
``<stem>-000.mcap``, ``<stem>-001.mcap``, ... each started once the previous one holds
``split_bytes``. :func:`run_recorder` runs one until SIGINT/SIGTERM/SIGHUP; a writer or status
thread that dies makes it raise.

With ``view=True`` the recorder also writes what a viewer needs, derived from what it records
(:class:`catavs.view.scene.SceneBuilder`): ``catavs/<robot>/view/{tf,scene,annotations,calibration}``
(``foxglove.FrameTransforms``, ``SceneUpdate``, ``ImageAnnotations``, ``CameraCalibration``), at
the log time of the message they come from, counted as ``view_written``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import signal
import threading
import time
from collections import Counter, deque
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

import zenoh
from mcap.well_known import MessageEncoding, SchemaEncoding

from catavs.errors import CatavsError, RecordingError
from catavs.recording import ROBOTS, McapSink
from catavs.schemas.base import Message
from catavs.schemas.generate import schema_json
from catavs.schemas.runtime import MESSAGE_REGISTRY, ServiceStatus

from .config import ROOT, live_key, loopback, status_key, zenoh_config
from .wire import BINARY, JSON, DecodeError, decode, decode_any, encode, parse_encoding, schema_tag

__all__ = ["Recorder", "recorder_qos_rule", "recorder_zid", "run_recorder"]

log = logging.getLogger(__name__)
METADATA = "catavs.recorder"


def recorder_zid(name: str, port: int) -> str:
    """A fixed Zenoh id for the recorder ``name`` of the launch on ``port`` (32 hex digits)."""
    return hashlib.sha256(f"catavs-recorder/{port}/{name}".encode()).hexdigest()[:32].lstrip("0") or "1"


def recorder_qos_rule(zids: list[str]) -> dict:
    """A router ``qos.network`` rule: puts to the sessions ``zids`` (the recorders) are dropped when
    the link to them is full, instead of blocking the producers (their BLOCK congestion control is
    overwritten on that egress only)."""
    return {"id": "catavs_recorders_never_block", "zids": list(zids), "messages": ["put", "delete"],
            "flows": ["egress"], "overwrite": {"congestion_control": "drop"}}


def _publish_time_ns(data: bytes, default: int) -> int:
    try:
        ts = json.loads(data).get("timestamp")
        t = int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"])
        return t if 0 <= t < 2**64 else default
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError):
        return default


class _Item(NamedTuple):
    topic: str
    encoding: str
    data: bytes
    log_time: int


class Recorder:
    """Records ``key_expr`` (default ``catavs/**``) from the router at ``tcp/127.0.0.1:<port>``
    into ``path``; a context manager (``start()`` / ``stop()``). ``counts`` is per topic,
    :meth:`gaps` the messages missing per topic (module docstring)."""

    def __init__(self, path: str | Path, connect_port: int, *, namespace: str | None = None,
                 key_expr: str = "catavs/**", registry: dict[str, type[Message]] = MESSAGE_REGISTRY,
                 chunk_size: int = 1024 * 1024, compression: str = "zstd",
                 split_bytes: int | None = None, status_period_s: float = 1.0,
                 flush_period_s: float | None = 1.0, name: str = "recorder",
                 fifo_capacity: int = 1024, queue_bytes: int = 256 * 1024 * 1024,
                 topics: list[str] | None = None, config: zenoh.Config | None = None,
                 keep_existing: bool = False, zid: str | None = None,
                 max_message_bytes: int = 64 * 1024 * 1024, drop_when_full: bool = False,
                 view: bool = False) -> None:
        self.path, self.name, self.key_expr, self.registry = Path(path), name, key_expr, registry
        self._topics = [zenoh.KeyExpr(t) for t in topics] if topics else None
        self._config = config if config is not None else zenoh_config("client", connect=[loopback(connect_port)],
                                                                      namespace=namespace)
        if zid is not None:
            self._config.insert_json5("id", json.dumps(zid))
        self._keep_existing = keep_existing
        self._max_message_bytes = max_message_bytes
        self._drop_when_full = drop_when_full
        self._sink_args = {"chunk_size": chunk_size, "compression": compression}
        self._split_bytes, self._capacity, self._queue_bytes = split_bytes, fifo_capacity, queue_bytes
        self._status_period_s, self._flush_period_s = status_period_s, flush_period_s
        self.files: list[Path] = []
        self.counters: Counter[str] = Counter(received=0, written=0, unknown_schema=0)
        self._lock = threading.Lock()  # the sink and ``counters``
        self._stopping = threading.Event()
        self._sink: McapSink | None = None
        self._dirty = False
        self._session = self._sub = self._status_sub = self._token = self._status_pub = None
        self._channels: dict[tuple[str, str], tuple[int, bool]] = {}
        self._threads: list[threading.Thread] = []
        self._view = _ViewDeriver() if view else None
        # the intake (Zenoh callbacks): its own lock, never held while writing
        self._qcv = threading.Condition()
        self._queue: deque[_Item] = deque()
        self._qsize = 0
        self._closing = False
        self._intake: Counter[str] = Counter()  # received, queue_dropped, dropped:<topic>
        self._published: dict[str, dict[str, int]] = {}  # producer -> {topic: published}
        self._t0_wall, self._t0_mono = time.time_ns(), time.monotonic_ns()
        self.error: str | None = None  # why writing stopped (disk full)
        self.fatal: str | None = None  # a thread that died

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic (a copy)."""
        with self._lock:
            return {k[6:]: v for k, v in self.counters.items() if k.startswith("topic:")}

    def gaps(self) -> dict[str, int]:
        """Messages missing per topic: published (the producers' statuses) minus written, and at
        least what the recorder dropped itself; only topics with a gap."""
        with self._lock:
            return self._gaps()

    def _gaps(self) -> dict[str, int]:
        """:meth:`gaps`; the caller holds the lock."""
        with self._qcv:
            published: Counter[str] = Counter()
            for per_topic in self._published.values():
                published.update(per_topic)
            dropped = {k[8:]: v for k, v in self._intake.items() if k.startswith("dropped:")}
        written = {k[6:]: v for k, v in self.counters.items() if k.startswith("topic:")}
        lost = {k[5:]: v for k, v in self.counters.items() if k.startswith("lost:")}
        out = {}
        for topic in set(published) | set(dropped) | set(lost):
            n = max(published.get(topic, 0) - written.get(topic, 0), dropped.get(topic, 0) + lost.get(topic, 0))
            if n > 0:
                out[topic] = n
        return dict(sorted(out.items()))

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def start(self) -> None:
        """Open the first file and the session; subscribe; then declare ``catavs/@live/<name>``."""
        self._open_file()
        try:
            self._session = zenoh.open(self._config)
            self._status_pub = self._session.declare_publisher(status_key(self.name))
            self._status_sub = self._session.declare_subscriber(f"{ROOT}/@control/status/*", self._on_status)
            self._pump = None
            if self._drop_when_full:  # a callback that never blocks
                self._sub = self._session.declare_subscriber(self.key_expr, self._on_sample)
            else:  # lossless: a FIFO channel, moved into the queue by a thread (Zenoh backpressure when full)
                self._sub = self._session.declare_subscriber(self.key_expr, zenoh.handlers.FifoChannel(self._capacity))
                self._pump = threading.Thread(target=self._guarded, args=(self._pump_loop,), name=f"{self.name}-pump")
                self._pump.start()
            self._threads = [threading.Thread(target=self._guarded, args=(loop,), name=f"{self.name}-{what}")
                             for loop, what in ((self._write_loop, "writer"), (self._period_loop, "period"))]
            for thread in self._threads:
                thread.start()
            self._token = self._session.liveliness().declare_token(live_key(self.name))
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Stop receiving, write what was received, finish the file, close the session; idempotent."""
        if self._session is None:
            if self._sink is not None:
                self._close_sink()
            return
        try:
            if self._token is not None:
                self._token.undeclare()
            if self._sub is not None:
                self._sub.undeclare()
            if getattr(self, "_pump", None) is not None:
                self._pump.join()  # the channel drained into the queue
            with self._qcv:
                self._closing = True
                self._qcv.notify_all()
            self._stopping.set()
            for thread in self._threads:
                thread.join()
            if self._status_sub is not None:
                self._status_sub.undeclare()
            with self._lock:
                self._close_sink()
            self._publish_status("stopped")
        finally:
            self._session.close()
            self._session = None

    def _guarded(self, target) -> None:
        try:
            target()
        except BaseException as exc:  # noqa: BLE001  (reported: run_recorder raises)
            self.fatal = f"{threading.current_thread().name} died: {type(exc).__name__}: {exc}"
            log.error("%s: %s", self.name, self.fatal)

    # --- intake (Zenoh callbacks: append or drop, never block) ------------------------------------
    def _log_time(self) -> int:
        return self._t0_wall + (time.monotonic_ns() - self._t0_mono)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._topics is not None and not any(t.intersects(sample.key_expr) for t in self._topics):
            return  # not asked for (``topics``)
        item = _Item(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(), self._log_time())
        with self._qcv:
            self._intake["received"] += 1
            if len(item.data) > self._max_message_bytes:
                self._intake["too_large"] += 1
                self._intake[f"dropped:{item.topic}"] += 1
                if self._intake["too_large"] <= 10:
                    log.warning("%s: dropped a %d-byte message on %s (more than %d)", self.name, len(item.data),
                                item.topic, self._max_message_bytes)
                return
            if self._closing:
                self._intake["queue_dropped"] += 1
                self._intake[f"dropped:{item.topic}"] += 1
                return
            while not self._drop_when_full and not self._closing and self._queue and (
                    len(self._queue) >= self._capacity or self._qsize + len(item.data) > self._queue_bytes):
                self._qcv.wait(0.1)  # lossless: hold the sender (Zenoh backpressure), as a FIFO channel does
            self._queue.append(item)
            self._qsize += len(item.data)
            while len(self._queue) > self._capacity or (self._qsize > self._queue_bytes and len(self._queue) > 1):
                old = self._queue.popleft()  # drop policy: the oldest queued sample
                self._qsize -= len(old.data)
                self._intake["queue_dropped"] += 1
                self._intake[f"dropped:{old.topic}"] += 1
                n = self._intake["queue_dropped"]
                if n <= 10 or n % 1000 == 0:
                    log.warning("%s: queue full (%d messages, %d bytes): dropped a message on %s (%d so far)",
                                self.name, len(self._queue), self._qsize, old.topic, n)
            self._qcv.notify()

    def _pump_loop(self) -> None:
        handler = self._sub.handler
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:  # undeclared and drained
                return
            self._on_sample(sample)

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(sample.payload.to_bytes(), str(sample.encoding), ServiceStatus)
        except DecodeError:
            return
        if st.name == self.name:
            return
        per_topic = {k[10:]: v for k, v in st.counters.items() if k.startswith("published:") and self._wanted(k[10:])}
        with self._qcv:
            self._published[st.name] = per_topic

    def _wanted(self, topic: str) -> bool:
        try:
            key = zenoh.KeyExpr(topic)
        except zenoh.ZError:
            return False
        return zenoh.KeyExpr(self.key_expr).intersects(key) and (
            self._topics is None or any(t.intersects(key) for t in self._topics))

    # --- files ------------------------------------------------------------------------------------
    def _free_stem(self) -> None:
        """keep_existing: move ``self.path`` to ``<stem>.<n><suffix>`` until neither it nor its first
        split file exists (a restarted recorder never writes over, or continues, an earlier run)."""
        base, n = self.path, 0
        while self.path.exists() or self.path.with_name(f"{self.path.stem}-000{self.path.suffix}").exists():
            n += 1
            self.path = base.with_name(f"{base.stem}.{n}{base.suffix}")

    def _open_file(self) -> None:
        if self._keep_existing and not self.files:
            self._free_stem()
        if self._split_bytes is None:
            path = self.path
        else:
            path = self.path.with_name(f"{self.path.stem}-{len(self.files):03d}{self.path.suffix}")
        self._sink = McapSink(path, created_by=f"catavs {self.name}", **self._sink_args)
        self._channels = {}
        self.files.append(path)

    def _close_sink(self) -> None:
        """The gaps and clocks as a metadata record, then finish the file (the caller holds the lock,
        or no thread runs)."""
        sink = self._sink
        if sink is None or sink.closed:
            return
        try:
            if sink.error is None:
                gaps = self._gaps()
                sink.add_metadata(METADATA, {
                    "clock": "log_time = start_wall_ns + monotonic time since the start",
                    "start_wall_ns": str(self._t0_wall), "end_wall_ns": str(time.time_ns()),
                    "end_log_time_ns": str(self._log_time()),
                    "gaps": json.dumps(gaps), "gap_total": str(sum(gaps.values())),
                    "queue_dropped": str(self._intake["queue_dropped"])})
            sink.close()
        except RecordingError as err:
            self._write_failed(err)

    def _write_failed(self, err: RecordingError) -> None:
        if self.error is None:
            self.error = str(err)
            log.error("%s: %s; recording stopped after %d messages (the file is readable up to its last complete "
                      "chunk; what arrives now is counted as lost)", self.name, err, self.counters["written"])

    def _channel(self, topic: str, encoding: str) -> tuple[int, bool]:
        """(channel id, schema known) for ``topic`` carrying ``encoding`` in the current file."""
        found = self._channels.get((topic, encoding))
        if found is None:
            found = self._channels[(topic, encoding)] = self._register(topic, encoding)
        return found

    def _register(self, topic: str, encoding: str) -> tuple[int, bool]:
        mime, tag = parse_encoding(encoding)
        name, _, version = (tag or "").rpartition("/")
        cls = self.registry.get(name)
        assert self._sink is not None
        if mime == "application/json" and cls is not None and version == str(cls.SCHEMA_VERSION):
            data = json.dumps(schema_json(cls), separators=(",", ":")).encode("utf-8")
            schema_id = self._sink.schema(cls.SCHEMA_NAME, SchemaEncoding.JSONSchema, data)
            return self._sink.channel(topic, MessageEncoding.JSON, schema_id,
                                      {"schema_version": version}), True
        schema_id = self._sink.schema(name or tag or "", "", b"")
        message_encoding = MessageEncoding.JSON if mime == "application/json" else str(encoding)
        return self._sink.channel(topic, message_encoding, schema_id, {"zenoh_encoding": str(encoding)}), False

    def _write_loop(self) -> None:
        while True:
            with self._qcv:
                while not self._queue and not self._closing:
                    self._qcv.wait()
                if not self._queue:
                    return  # closing and drained
                item = self._queue.popleft()
                self._qsize -= len(item.data)
                self._qcv.notify_all()  # room for a held sender
            with self._lock:
                self.counters["received"] += 1
                if self.error is not None:
                    self.counters["lost"] += 1
                    self.counters[f"lost:{item.topic}"] += 1
                    continue
                try:
                    self._write(item.topic, item.encoding, item.data, item.log_time)
                except RecordingError as err:  # the disk: nothing more can be written
                    self._write_failed(err)
                    self.counters["lost"] += 1
                    self.counters[f"lost:{item.topic}"] += 1
                except Exception as exc:  # noqa: BLE001  (one bad message; keep draining)
                    self.counters["write_error"] += 1
                    self.counters[f"lost:{item.topic}"] += 1
                    if self.counters["write_error"] <= 10:
                        log.error("%s: cannot record a message on %s: %s: %s",
                                  self.name, item.topic, type(exc).__name__, exc)

    def _as_json(self, encoding: str, data: bytes) -> tuple[str, bytes]:
        """A binary image sample (:mod:`.wire`) becomes its JSON (base64 data, as Foxglove reads)."""
        mime, tag = parse_encoding(encoding)
        if mime != BINARY:
            return encoding, data
        cls = self.registry.get((tag or "").rpartition("/")[0])
        if cls is None or getattr(cls, "BINARY_FIELD", None) is None:
            return encoding, data
        message = decode_any(data, encoding, (cls,))
        return f"{JSON};{schema_tag(cls)}", message.model_dump_json().encode("utf-8")

    def _write(self, topic: str, encoding: str, data: bytes, log_time: int) -> None:
        encoding, data = self._as_json(encoding, data)
        channel_id, known = self._channel(topic, encoding)
        self.counters["unknown_schema"] += not known
        self._sink.write(channel_id, topic, data, log_time, _publish_time_ns(data, log_time))
        self.counters["written"] += 1
        self.counters[f"topic:{topic}"] += 1
        self._dirty = True
        if self._view is not None:
            for derived_topic, message in self._view.derive(topic, encoding, data, self.registry):
                self._write_derived(derived_topic, message, log_time)
        if self._split_bytes is not None and self._sink.size >= self._split_bytes:
            self._close_sink()
            self._open_file()

    def _write_derived(self, topic: str, message: Message, log_time: int) -> None:
        """A view message (:mod:`catavs.view.scene`) under its own class's schema."""
        cls = type(message)
        key = (topic, f"view:{cls.SCHEMA_NAME}")
        found = self._channels.get(key)
        if found is None:
            data = json.dumps(schema_json(cls), separators=(",", ":")).encode("utf-8")
            schema_id = self._sink.schema(cls.SCHEMA_NAME, SchemaEncoding.JSONSchema, data)
            found = self._channels[key] = (self._sink.channel(topic, MessageEncoding.JSON, schema_id,
                                                              {"schema_version": str(cls.SCHEMA_VERSION),
                                                               "derived": "catavs.view.scene"}), True)
        payload = message.model_dump_json().encode("utf-8")
        self._sink.write(found[0], topic, payload, log_time, _publish_time_ns(payload, log_time))
        self.counters["view_written"] += 1
        self.counters[f"topic:{topic}"] += 1

    def _period_loop(self) -> None:
        flush_every, status_every = self._flush_period_s, self._status_period_s
        tick = min(status_every, flush_every) if flush_every is not None else status_every
        last_flush = last_status = time.monotonic()
        self._publish_status("running")
        while not self._stopping.wait(tick):
            now = time.monotonic()
            if flush_every is not None and now - last_flush >= flush_every:
                last_flush = now
                with self._lock:
                    if self._dirty and self._sink is not None and self.error is None:
                        try:
                            self._sink.flush()
                        except RecordingError as err:
                            self._write_failed(err)
                        self._dirty = False
            if now - last_status >= status_every:
                last_status = now
                self._publish_status("running")

    def status_counters(self) -> dict[str, int]:
        """Every counter of the status (module docstring)."""
        gaps = self.gaps()
        with self._qcv:
            intake = {"queue_dropped": self._intake["queue_dropped"], "too_large": self._intake["too_large"]}
        with self._lock:
            counters = {k: v for k, v in self.counters.items() if not k.startswith("lost:")}
        return {**counters, **intake, "lost": counters.get("lost", 0), **{f"gap:{t}": n for t, n in gaps.items()}}

    def _publish_status(self, state: str) -> None:
        if self._status_pub is None:
            return
        if self.error is not None:
            state = f"failed: {self.error}"
        payload, encoding = encode(ServiceStatus(name=self.name, counters=self.status_counters(), state=state))
        self._status_pub.put(payload, encoding=encoding)


class _ViewDeriver:
    """``view=True``: the transforms, scene, image annotations and camera calibration a viewer
    needs (:class:`catavs.view.scene.SceneBuilder`), derived from what is recorded and written
    alongside (``catavs/<robot>/view/...``), so a recording opened in Foxglove shows what the live
    view shows. A robot whose view topics already arrive on the wire (a replay of a recording that
    has them) is not derived again."""

    _KINDS = ("sim/scenario", "camera/info", "sim/pose", "sim/state", "tracker/sites", "tracker/dots",
              "controller/features")

    def __init__(self) -> None:
        self._builders: dict = {}
        self._replayed: set[str] = set()

    def derive(self, topic: str, encoding: str, data: bytes, registry) -> list:
        from catavs.view.scene import SceneBuilder

        parts = topic.split("/", 2)
        if len(parts) != 3 or parts[0] != "catavs" or parts[1] not in ROBOTS:
            return []
        robot, kind = parts[1], parts[2]
        if kind.startswith("view/"):
            self._replayed.add(robot)
            return []
        if robot in self._replayed or kind not in self._KINDS:
            return []
        mime, tag = parse_encoding(encoding)
        cls = registry.get((tag or "").rpartition("/")[0])
        if mime != JSON or cls is None:
            return []
        try:
            message = cls.model_validate_json(data)
        except ValueError:
            return []
        builder = self._builders.get(robot)
        if builder is None:
            builder = self._builders[robot] = SceneBuilder(robot)
        return builder.feed(kind, message)


def run_recorder(path: str | Path, connect_port: int, stop_event=None, **options) -> dict:
    """Record until SIGINT/SIGTERM/SIGHUP (or ``stop_event``), finish the file; returns ``{files,
    counts, counters, gaps, error}``. Options are :class:`Recorder`'s. Signal handlers are
    installed only when called from the main thread, and restored on return. CatavsError when a
    writer or status thread died."""
    stop_event = stop_event if stop_event is not None else threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[signum] = signal.signal(signum, lambda *_: stop_event.set())
    try:
        with Recorder(path, connect_port, **options) as recorder:
            while not stop_event.wait(0.5):
                if recorder.fatal is not None:
                    raise CatavsError(f"recorder {recorder.name}: {recorder.fatal}")
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return {"files": [str(p) for p in recorder.files], "counts": recorder.counts,
            "counters": recorder.status_counters(), "gaps": recorder.gaps(), "error": recorder.error}
