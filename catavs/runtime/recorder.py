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

Times are integer nanoseconds: ``log_time`` is the receive time, ``time.time_ns()`` (wall clock)
when the writer thread takes the sample from the FIFO channel; ``publish_time`` is the message's
``timestamp`` field when it has one (the clock of its producer), else the receive time.

Samples arrive through a FIFO channel handler drained by the recorder's own writer thread; nothing
is written inside a Zenoh callback. Files are chunked and zstd-compressed and written through to
the OS chunk by chunk; every ``flush_period_s`` (None: only when a chunk is full) the chunk in
progress is written too, so a crash loses at most one chunk or one period. Every
``status_period_s`` a :class:`~catavs.schemas.runtime.ServiceStatus` is published on
``catavs/@control/status/<name>`` (counters ``received``, ``written``, ``unknown_schema``,
``write_error`` and ``topic:<topic>``). ``topics`` (key expressions) keeps only what matches one. With
``split_bytes``, files are ``<stem>-000.mcap``, ``<stem>-001.mcap``, ... each started once the
previous one holds ``split_bytes``. :func:`run_recorder` runs one until SIGINT/SIGTERM.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections import Counter
from pathlib import Path
from types import TracebackType

import zenoh
from mcap.well_known import MessageEncoding, SchemaEncoding

from catavs.schemas.base import Message
from catavs.schemas.generate import schema_json
from catavs.schemas.runtime import MESSAGE_REGISTRY, ServiceStatus

from .bag import McapSink
from .config import live_key, loopback, status_key, zenoh_config
from .wire import BINARY, JSON, decode_any, encode, parse_encoding, schema_tag

__all__ = ["Recorder", "run_recorder"]

log = logging.getLogger(__name__)


def _publish_time_ns(data: bytes, default: int) -> int:
    try:
        ts = json.loads(data).get("timestamp")
        t = int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"])
        return t if 0 <= t < 2**64 else default
    except (ValueError, TypeError, KeyError, AttributeError):
        return default


class Recorder:
    """Records ``key_expr`` (default ``catavs/**``) from the router at ``tcp/127.0.0.1:<port>``
    into ``path``; a context manager (``start()`` / ``stop()``). ``counts`` is per topic."""

    def __init__(self, path: str | Path, connect_port: int, *, namespace: str | None = None,
                 key_expr: str = "catavs/**", registry: dict[str, type[Message]] = MESSAGE_REGISTRY,
                 chunk_size: int = 1024 * 1024, compression: str = "zstd",
                 split_bytes: int | None = None, status_period_s: float = 1.0,
                 flush_period_s: float | None = 1.0, name: str = "recorder",
                 fifo_capacity: int = 1024, topics: list[str] | None = None,
                 config: zenoh.Config | None = None, keep_existing: bool = False) -> None:
        self.path, self.name, self.key_expr, self.registry = Path(path), name, key_expr, registry
        self._topics = [zenoh.KeyExpr(t) for t in topics] if topics else None
        self._config = config if config is not None else zenoh_config("client", connect=[loopback(connect_port)],
                                                                      namespace=namespace)
        self._keep_existing = keep_existing
        self._sink_args = {"chunk_size": chunk_size, "compression": compression}
        self._split_bytes, self._capacity = split_bytes, fifo_capacity
        self._status_period_s, self._flush_period_s = status_period_s, flush_period_s
        self.files: list[Path] = []
        self.counters: Counter[str] = Counter(received=0, written=0, unknown_schema=0)
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._sink: McapSink | None = None
        self._dirty = False
        self._session = self._sub = self._token = self._status_pub = None
        self._channels: dict[tuple[str, str], tuple[int, bool]] = {}
        self._threads: list[threading.Thread] = []

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic (a copy)."""
        with self._lock:
            return {k[6:]: v for k, v in self.counters.items() if k.startswith("topic:")}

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
            self._sub = self._session.declare_subscriber(self.key_expr,
                                                         zenoh.handlers.FifoChannel(self._capacity))
            self._threads = [threading.Thread(target=self._write_loop, name=f"{self.name}-writer"),
                             threading.Thread(target=self._period_loop, name=f"{self.name}-period")]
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
                self._sink.close()
            return
        try:
            if self._token is not None:
                self._token.undeclare()
            if self._sub is not None:
                self._sub.undeclare()  # the writer drains the channel, then its recv() fails
            self._stopping.set()
            for thread in self._threads:
                thread.join()
            with self._lock:
                if self._sink is not None:
                    self._sink.close()
            self._publish_status("stopped")
        finally:
            self._session.close()
            self._session = None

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
        handler = self._sub.handler
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:  # undeclared and drained
                return
            log_time = time.time_ns()
            if self._topics is not None and not any(t.intersects(sample.key_expr) for t in self._topics):
                continue  # not asked for (``topics``)
            topic, data = str(sample.key_expr), sample.payload.to_bytes()
            with self._lock:
                self.counters["received"] += 1
                try:
                    self._write(topic, str(sample.encoding), data, log_time)
                except Exception as exc:  # keep draining: a stuck FIFO would stall the publishers
                    self.counters["write_error"] += 1
                    if self.counters["write_error"] <= 10:
                        log.error("%s: cannot record a message on %s: %s: %s",
                                  self.name, topic, type(exc).__name__, exc)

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
        if self._split_bytes is not None and self._sink.size >= self._split_bytes:
            self._sink.close()
            self._open_file()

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
                    if self._dirty and self._sink is not None:
                        self._sink.flush()
                        self._dirty = False
            if now - last_status >= status_every:
                last_status = now
                self._publish_status("running")

    def _publish_status(self, state: str) -> None:
        if self._status_pub is None:
            return
        with self._lock:
            counters = dict(self.counters)
        payload, encoding = encode(ServiceStatus(name=self.name, counters=counters, state=state))
        self._status_pub.put(payload, encoding=encoding)


def run_recorder(path: str | Path, connect_port: int, stop_event=None, **options) -> dict:
    """Record until SIGINT/SIGTERM (or ``stop_event``), finish the file; returns ``{files, counts,
    counters}``. Options are :class:`Recorder`'s. Signal handlers are installed only when called
    from the main thread, and restored on return."""
    stop_event = stop_event if stop_event is not None else threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[signum] = signal.signal(signum, lambda *_: stop_event.set())
    try:
        with Recorder(path, connect_port, **options) as recorder:
            while not stop_event.wait(0.5):
                pass
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return {"files": [str(p) for p in recorder.files], "counts": recorder.counts,
            "counters": dict(recorder.counters)}
