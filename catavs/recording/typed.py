"""The typed layer of recordings: our schemas' messages in and out of the MCAP core.

Each topic is one channel, registered on its first write with the JSON Schema of the message class
(schema encoding ``jsonschema``, schema name the class's ``SCHEMA_NAME``, e.g. ``catavs.Features``
or ``foxglove.PoseInFrame``); messages are the model's JSON (message encoding ``json``), which
Foxglove opens directly.

Times are integer nanoseconds. ``log_time_ns`` is the time the caller assigns the message: for a
simulation run, simulation time counted from the start of the run (the same clock as the message's
``timestamp``); for the distributed runtime, the recorder's receive time. ``publish_time_ns`` is
when the message was produced (defaults to ``log_time_ns``).

Unfinished files are read as :func:`catavs.recording.core.iter_records` reads them (up to the last
complete chunk, with a :class:`~catavs.recording.core.TruncatedRecordingWarning`).

Example::

    from catavs.recording import RunRecorder, read_messages, sim_topics
    topics = sim_topics("arm")
    with RunRecorder("run.mcap", created_by="catavs sim") as rec:
        rec.write(topics.features, features_message, log_time_ns=t_ns)
    for msg in read_messages("run.mcap", topics.features, FeaturesMessage): ...
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Literal, NamedTuple, TypeVar

from mcap.well_known import MessageEncoding, SchemaEncoding
from pydantic import ValidationError

from catavs.errors import RecordingError, first_error, validation_reason
from catavs.schemas.base import Message
from catavs.schemas.generate import schema_json
from catavs.schemas.runtime import MESSAGE_REGISTRY

from .core import COMPRESSIONS, McapSink, iter_records

__all__ = ["RunMessage", "RunRecorder", "read_messages", "read_run", "recorded_messages"]

log = logging.getLogger(__name__)

_UINT64_MAX = 2**64 - 1

M = TypeVar("M", bound=Message)


# --- writing --------------------------------------------------------------------------------------


def _check_time_ns(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int (nanoseconds), got {type(value).__name__}")
    if not 0 <= value <= _UINT64_MAX:
        raise ValueError(f"{name} must be in [0, 2**64), got {value}")
    return value


class RunRecorder:
    """Writes messages to an MCAP file; use as a context manager.

    Parameters: path, the ``.mcap`` file (overwritten); created_by, what wrote it (e.g.
    ``"catavs sim"``), stored with the catavs version in the ``catavs`` metadata record, together
    with ``metadata`` (str -> str); compression, "zstd" (default), "lz4" or "none"; chunk_size,
    bytes of messages per chunk before it is compressed and written.

    The file is finished (summary, indexes, footer) when the ``with`` block ends, also when it ends
    with an exception, so what was written stays readable by any MCAP reader. The bytes go through
    a :class:`~catavs.recording.core.McapSink` (not fsynced: a simulation run can be run again).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        created_by: str = "catavs",
        metadata: Mapping[str, str] | None = None,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        chunk_size: int = 1024 * 1024,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, "
                             f"got {compression!r}")
        self.path = Path(path)
        self._created_by = created_by
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._compression = compression
        self._chunk_size = int(chunk_size)
        self._sink: McapSink | None = None
        self._schema_ids: dict[type[Message], int] = {}
        self._channels: dict[str, tuple[int, type[Message]]] = {}
        self._closed = False

    def __enter__(self) -> RunRecorder:
        if self._sink is not None or self._closed:
            raise RuntimeError("a RunRecorder can be entered only once")
        self._sink = McapSink(self.path, created_by=self._created_by, chunk_size=self._chunk_size,
                              compression=self._compression, metadata=self._metadata, durable=False)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Finish the MCAP file (summary, indexes, footer) and close it; idempotent."""
        self._closed = True
        if self._sink is not None:
            try:
                self._sink.close()
            except RecordingError as exc:
                raise self._write_error(exc) from None

    def _write_error(self, exc: RecordingError) -> RecordingError:
        return RecordingError(f"{exc} (the file holds what was written before: read it, "
                              "or catavs bag recover it)")

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic (a copy)."""
        return {} if self._sink is None else dict(self._sink.counts)

    def write(
        self, topic: str, message: Message, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append ``message`` to ``topic``.

        The first write to a topic registers its channel with the schema of ``type(message)``;
        every later write to that topic must use the same class (TypeError otherwise).
        Times are integer nanoseconds (see the module docstring for the clocks).
        """
        sink = self._open_sink()
        if not isinstance(message, Message) or not type(message).SCHEMA_NAME:
            raise TypeError(f"message must be a Message with a SCHEMA_NAME, "
                            f"got {type(message).__name__}")
        log_time_ns = _check_time_ns("log_time_ns", log_time_ns)
        publish_time_ns = _check_time_ns(
            "publish_time_ns", log_time_ns if publish_time_ns is None else publish_time_ns
        )
        try:
            channel_id = self._channel_for(sink, topic, type(message))
            sink.write(channel_id, topic, message.model_dump_json().encode("utf-8"), log_time_ns,
                       publish_time_ns)
        except RecordingError as exc:
            self._closed = True
            _close_quietly(sink)
            raise self._write_error(exc) from None

    def flush(self) -> None:
        """Write the chunk in progress (no fsync).

        Everything written before a flush survives a crash (see :func:`read_run`); flushing often
        costs compression ratio.
        """
        sink = self._open_sink()
        try:
            sink.flush()
        except RecordingError as exc:
            self._closed = True
            _close_quietly(sink)
            raise self._write_error(exc) from None

    def _open_sink(self) -> McapSink:
        if self._sink is None or self._closed:
            raise RuntimeError("RunRecorder is not open; use it in a with block")
        return self._sink

    def _channel_for(self, sink: McapSink, topic: str, cls: type[Message]) -> int:
        known = self._channels.get(topic)
        if known is not None:
            channel_id, known_cls = known
            if known_cls is not cls:
                raise TypeError(f"topic {topic!r} carries {known_cls.__name__}, "
                                f"not {cls.__name__}")
            return channel_id
        if not topic:
            raise ValueError("topic must be a non-empty string")
        schema_id = self._schema_ids.get(cls)
        if schema_id is None:
            data = json.dumps(schema_json(cls), separators=(",", ":")).encode("utf-8")
            schema_id = sink.schema(cls.SCHEMA_NAME, SchemaEncoding.JSONSchema, data)
            self._schema_ids[cls] = schema_id
        channel_id = sink.channel(topic, MessageEncoding.JSON, schema_id,
                                  {"schema_version": str(cls.SCHEMA_VERSION)})
        self._channels[topic] = (channel_id, cls)
        return channel_id


def _close_quietly(sink: McapSink) -> None:
    """Close a sink whose writes already failed (its file stays readable up to its last chunk)."""
    try:
        sink.close()
    except RecordingError:
        pass


# --- reading --------------------------------------------------------------------------------------


class RunMessage(NamedTuple):
    """One decoded message of a recording."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: dict


def read_run(path: str | Path, topics: Iterable[str] | None = None,
             bad: Counter | None = None) -> Iterator[RunMessage]:
    """Iterate over the messages of a recording, in file (write) order.

    Yields ``RunMessage(topic, schema_name, log_time_ns, data)`` with ``data`` the decoded JSON
    dict; ``topics``, if given, keeps only those topics. The file is checked at the call (missing,
    not a file, not MCAP: RecordingError); damage found while reading also raises RecordingError.
    An unfinished file is recovered linearly with a
    :class:`~catavs.recording.core.TruncatedRecordingWarning`.

    ``bad`` (a Counter): a message that is not JSON (``not_json``) or whose channel's message
    encoding is not JSON (``not_json_encoding``) is skipped and counted there by reason instead
    of failing the whole file (the readers of the runtime: replay, reprocess, results).
    """
    return _decoded(Path(path), iter_records(path, topics), bad)


def _decoded(path: Path, records, bad: Counter | None) -> Iterator[RunMessage]:
    for schema, channel, message in records:
        if channel.message_encoding != MessageEncoding.JSON and bad is not None:
            bad["not_json_encoding"] += 1
            continue
        if channel.message_encoding != MessageEncoding.JSON:
            raise RecordingError(
                f"not a catavs recording: {path} topic {channel.topic} has message encoding "
                f"{channel.message_encoding!r}, expected 'json'"
            )
        try:
            data = json.loads(message.data)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            if bad is not None:
                bad["not_json"] += 1
                continue
            raise RecordingError(
                f"{path}: message on {channel.topic} at {message.log_time} ns "
                f"is not JSON: {exc}"
            ) from exc
        yield RunMessage(
            topic=channel.topic,
            schema_name=schema.name if schema is not None else "",
            log_time_ns=int(message.log_time),
            data=data,
        )


def read_messages(path: str | Path, topic: str, cls: type[M]) -> Iterator[M]:
    """The messages of ``topic``, validated as ``cls`` (RecordingError if they do not fit)."""
    records = read_run(path, topics=[topic])

    def validated() -> Iterator[M]:
        for i, record in enumerate(records):
            if record.schema_name != cls.SCHEMA_NAME:
                raise RecordingError(
                    f"{path}: topic {topic} has schema {record.schema_name!r}, "
                    f"not {cls.SCHEMA_NAME!r} ({cls.__name__})"
                )
            try:
                yield cls.model_validate(record.data)
            except ValidationError as exc:
                raise RecordingError(
                    f"{path}: message {i} on {topic} is not a valid {cls.__name__} "
                    f"({exc.error_count()} errors; first at {first_error(exc, '(message)')})"
                ) from None

    return validated()


def recorded_messages(path: str | Path, topics: Iterable[str] | None = None,
                      bad: Counter | None = None) -> Iterator[tuple[str, int, Message | None]]:
    """``(topic, log_time_ns, message)`` of a recording, each message validated as the class its
    schema names (:data:`catavs.schemas.runtime.MESSAGE_REGISTRY`); a schema catavs does not know
    yields ``message = None``. A damaged message (not JSON, or not a valid message of its schema)
    is skipped and counted in ``bad`` by reason (the wire's drop reasons; logged: the first 10);
    without ``bad`` the first one raises RecordingError."""
    for rm in read_run(path, topics, bad):
        cls = MESSAGE_REGISTRY.get(rm.schema_name)
        if cls is None:
            yield rm.topic, rm.log_time_ns, None
            continue
        try:
            message = cls.model_validate(rm.data)
        except ValidationError as exc:
            reason, detail = validation_reason(exc)
            if bad is None:
                raise RecordingError(f"{path}: a message on {rm.topic} at {rm.log_time_ns} ns is not a valid "
                                     f"{rm.schema_name} ({detail})") from None
            bad[reason] += 1
            if sum(bad.values()) <= 10:
                log.warning("%s: skipped a message on %s at %d ns (%s: %s)", path, rm.topic, rm.log_time_ns,
                            reason, detail)
            continue
        yield rm.topic, rm.log_time_ns, message
