"""Recording runs to MCAP files, and reading them back.

A recording is a chunked, zstd-compressed MCAP file. Each topic is one channel, registered on its
first write with the JSON Schema of the message class (schema encoding ``jsonschema``, schema name
the class's ``SCHEMA_NAME``, e.g. ``catavs.Features`` or ``foxglove.PoseInFrame``); messages are
the model's JSON (message encoding ``json``), which Foxglove opens directly. The recorder knows
nothing about message contents: schema and encoding travel with each channel.

Times are integer nanoseconds. ``log_time_ns`` is the time the caller assigns the message: for a
simulation run, simulation time counted from the start of the run (the same clock as the message's
``timestamp``); for the distributed runtime, the recorder's receive time. ``publish_time_ns`` is
when the message was produced (defaults to ``log_time_ns``).

An unfinished file (the writer was killed before ``finish()``) has no summary or footer; the indexed
reader rejects it, so :func:`read_run` reads it linearly up to its last complete record, yielding
every message of the chunks that reached the disk, and warns with
:class:`TruncatedRecordingWarning`. The chunk in progress when the writer died is lost.

Example::

    from catavs.recording import RunRecorder, read_messages, sim_topics
    topics = sim_topics("arm")
    with RunRecorder("run.mcap", created_by="catavs sim") as rec:
        rec.write(topics.features, features_message, log_time_ns=t_ns)
    for msg in read_messages("run.mcap", topics.features, FeaturesMessage): ...
"""

from __future__ import annotations

import io
import json
import struct
import warnings
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Literal, NamedTuple, TypeVar

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import McapReader, NonSeekingReader, SeekingReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from pydantic import ValidationError

from catavs import __version__
from catavs.errors import RecordingError, first_error
from catavs.schemas.base import Message
from catavs.schemas.generate import schema_json

__all__ = [
    "METADATA_NAME",
    "ROBOTS",
    "RunMessage",
    "RunRecorder",
    "SimTopics",
    "TruncatedRecordingWarning",
    "read_messages",
    "read_metadata",
    "read_run",
    "sim_topics",
]

METADATA_NAME = "catavs"
"""Name of the MCAP metadata record every recording carries: ``{version, created_by, ...}``."""

_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length
_FOOTER_RECORD_SIZE = _RECORD_HEADER.size + 8 + 8 + 4
_UINT64_MAX = 2**64 - 1
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}

M = TypeVar("M", bound=Message)


# --- topics ---------------------------------------------------------------------------------------

ROBOTS = ("arm", "pioneer")


@dataclass(frozen=True)
class SimTopics:
    """Topic names of a simulation run of one robot (also valid Zenoh key expressions)."""

    scenario: str  # ScenarioMessage, once at the start
    features: str  # FeaturesMessage, each step
    command: str  # ArmCommandMessage or PioneerCommandMessage, each step
    pose: str  # PoseInFrame: true camera pose (arm eye-in-hand), target pose (eye-to-hand), robot (pioneer)
    state: str  # ArmStateMessage or PioneerStateMessage, each step

    def as_dict(self) -> dict[str, str]:
        """``{"scenario": ..., "features": ..., ...}``."""
        return dict(self.__dict__)


def sim_topics(robot: str) -> SimTopics:
    """The topics a simulation run of ``robot`` ("arm" or "pioneer") writes.

    ``catavs/<robot>/sim/scenario``, ``catavs/<robot>/controller/features`` (s, s*, error) and
    ``catavs/<robot>/sim/{command,pose,state}`` (the command as executed: commanded and applied).
    The distributed runtime publishes the same topics (:mod:`catavs.services`).
    """
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; expected one of {', '.join(ROBOTS)}")
    return SimTopics(
        scenario=f"catavs/{robot}/sim/scenario",
        features=f"catavs/{robot}/controller/features",
        command=f"catavs/{robot}/sim/command",
        pose=f"catavs/{robot}/sim/pose",
        state=f"catavs/{robot}/sim/state",
    )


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
    with an exception, so what was written stays readable by any MCAP reader.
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
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, "
                             f"got {compression!r}")
        self.path = Path(path)
        self._created_by = created_by
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._compression = _COMPRESSION[compression]
        self._chunk_size = int(chunk_size)
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schema_ids: dict[type[Message], int] = {}
        self._channels: dict[str, tuple[int, type[Message]]] = {}
        self._counts: dict[str, int] = {}
        self._closed = False

    def __enter__(self) -> RunRecorder:
        if self._writer is not None or self._closed:
            raise RuntimeError("a RunRecorder can be entered only once")
        try:
            self._stream = open(self.path, "wb")  # closed in close()
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc.strerror}") from exc
        try:
            self._writer = Writer(self._stream, chunk_size=self._chunk_size,
                                  compression=self._compression)
            self._writer.start(profile="", library=f"catavs/{__version__}; {LIBRARY_IDENTIFIER}")
            self._writer.add_metadata(
                METADATA_NAME,
                {**self._metadata, "version": __version__, "created_by": self._created_by},
            )
        except BaseException:
            self._stream.close()
            raise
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
        if self._closed or self._writer is None:
            self._closed = True
            return
        self._closed = True
        assert self._stream is not None
        try:
            self._writer.finish()
        except OSError as exc:  # disk full, a device that takes nothing: one line
            _close_quietly(self._stream)
            raise self._write_error(exc) from None
        try:
            self._stream.close()
        except OSError as exc:
            raise self._write_error(exc) from None

    def _write_error(self, exc: OSError) -> RecordingError:
        return RecordingError(f"cannot write recording {self.path}: {exc.strerror or exc} (the file holds what "
                              "was written before: read it, or catavs bag recover it)")

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic (a copy)."""
        return dict(self._counts)

    def write(
        self, topic: str, message: Message, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append ``message`` to ``topic``.

        The first write to a topic registers its channel with the schema of ``type(message)``;
        every later write to that topic must use the same class (TypeError otherwise).
        Times are integer nanoseconds (see the module docstring for the clocks).
        """
        writer = self._open_writer()
        if not isinstance(message, Message) or not type(message).SCHEMA_NAME:
            raise TypeError(f"message must be a Message with a SCHEMA_NAME, "
                            f"got {type(message).__name__}")
        log_time_ns = _check_time_ns("log_time_ns", log_time_ns)
        publish_time_ns = _check_time_ns(
            "publish_time_ns", log_time_ns if publish_time_ns is None else publish_time_ns
        )
        try:
            channel_id = self._channel_for(writer, topic, type(message))
            writer.add_message(
                channel_id=channel_id,
                log_time=log_time_ns,
                publish_time=publish_time_ns,
                data=message.model_dump_json().encode("utf-8"),
                sequence=self._counts[topic] % 2**32,
            )
        except OSError as exc:
            self._closed = True
            _close_quietly(self._stream)
            raise self._write_error(exc) from None
        self._counts[topic] += 1

    def flush(self) -> None:
        """Write the chunk in progress and flush the file (no fsync).

        Everything written before a flush survives a crash (see :func:`read_run`); flushing often
        costs compression ratio.
        """
        writer = self._open_writer()
        try:
            writer.flush()
        except OSError as exc:
            self._closed = True
            _close_quietly(self._stream)
            raise self._write_error(exc) from None

    def _open_writer(self) -> Writer:
        if self._writer is None or self._closed:
            raise RuntimeError("RunRecorder is not open; use it in a with block")
        return self._writer

    def _channel_for(self, writer: Writer, topic: str, cls: type[Message]) -> int:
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
            schema_id = writer.register_schema(
                name=cls.SCHEMA_NAME, encoding=SchemaEncoding.JSONSchema, data=data
            )
            self._schema_ids[cls] = schema_id
        channel_id = writer.register_channel(
            topic=topic,
            message_encoding=MessageEncoding.JSON,
            schema_id=schema_id,
            metadata={"schema_version": str(cls.SCHEMA_VERSION)},
        )
        self._channels[topic] = (channel_id, cls)
        self._counts[topic] = 0
        return channel_id


# --- reading --------------------------------------------------------------------------------------


def _close_quietly(stream) -> None:
    """Close a file whose writes already failed (its buffer cannot reach the disk either)."""
    try:
        stream.close()
    except OSError:
        pass


class TruncatedRecordingWarning(UserWarning):
    """A recording was not finished; it was read linearly up to its last complete record."""


class RunMessage(NamedTuple):
    """One decoded message of a recording."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: dict


class _Limited(io.RawIOBase):
    """A read-only view of the first ``limit`` bytes of a binary file."""

    def __init__(self, raw: IO[bytes], limit: int) -> None:
        self._raw = raw
        self._remaining = limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:  # type: ignore[override]
        n = min(len(buffer), self._remaining)
        data = self._raw.read(n) if n else b""
        buffer[: len(data)] = data
        self._remaining -= len(data)
        return len(data)


def _check_file(path: Path) -> bool:
    """Check that ``path`` is an MCAP file; return True if it was finished (has a footer)."""
    if not path.exists():
        raise RecordingError(f"recording not found: {path}")
    if not path.is_file():
        raise RecordingError(f"recording is not a file: {path}")
    try:
        with open(path, "rb") as f:
            head = f.read(len(_MAGIC))
            size = f.seek(0, io.SEEK_END)
            finished = False
            if size >= 2 * len(_MAGIC) + _FOOTER_RECORD_SIZE:
                f.seek(-(len(_MAGIC) + _FOOTER_RECORD_SIZE), io.SEEK_END)
                tail = f.read(_FOOTER_RECORD_SIZE + len(_MAGIC))
                finished = tail[0] == Opcode.FOOTER and tail.endswith(_MAGIC)
    except OSError as exc:
        raise RecordingError(f"cannot read recording {path}: {exc.strerror}") from exc
    if head != _MAGIC:
        raise RecordingError(f"not an MCAP file (bad magic bytes): {path}")
    return finished


def _complete_prefix(f: IO[bytes]) -> int:
    """Byte length of the longest prefix of an MCAP file that ends at a record boundary."""
    size = f.seek(0, io.SEEK_END)
    end = len(_MAGIC)
    while end + _RECORD_HEADER.size <= size:
        f.seek(end)
        _, length = _RECORD_HEADER.unpack(f.read(_RECORD_HEADER.size))
        record_end = end + _RECORD_HEADER.size + length
        if record_end > size:
            break
        end = record_end
    return end


def _reader(path: Path, f: IO[bytes], finished: bool) -> McapReader:
    if finished:
        return SeekingReader(f, validate_crcs=True)
    warnings.warn(
        TruncatedRecordingWarning(
            f"recording {path} was not finished (no footer); reading it linearly, "
            "the chunk in progress when the writer stopped is lost"
        ),
        stacklevel=3,
    )
    limit = _complete_prefix(f)
    f.seek(0)
    return NonSeekingReader(_Limited(f, limit), validate_crcs=True)


def _reading_error(path: Path, exc: Exception) -> RecordingError:
    return RecordingError(f"cannot read recording {path}: {type(exc).__name__}: {exc}")


def read_run(path: str | Path, topics: Iterable[str] | None = None,
             bad: Counter | None = None) -> Iterator[RunMessage]:
    """Iterate over the messages of a recording, in file (write) order.

    Yields ``RunMessage(topic, schema_name, log_time_ns, data)`` with ``data`` the decoded JSON
    dict; ``topics``, if given, keeps only those topics. The file is checked at the call (missing,
    not a file, not MCAP: RecordingError); damage found while reading also raises RecordingError.
    An unfinished file is recovered linearly (see the module docstring) with a
    :class:`TruncatedRecordingWarning`.

    ``bad`` (a Counter): a message that is not JSON (``not_json``) or whose channel's message
    encoding is not JSON (``not_json_encoding``) is skipped and counted there by reason instead
    of failing the whole file (the readers of :mod:`catavs.runtime`: replay, reprocess, results).
    """
    path = Path(path)
    finished = _check_file(path)
    wanted = None if topics is None else set(topics)
    return _iter_run(path, finished, wanted, bad)


def _iter_run(path: Path, finished: bool, topics: set[str] | None,
              bad: Counter | None = None) -> Iterator[RunMessage]:
    with open(path, "rb") as f:
        reader = _reader(path, f, finished)
        messages = reader.iter_messages(topics=topics, log_time_order=False)
        while True:
            try:
                schema, channel, message = next(messages)
            except StopIteration:
                return
            except EndOfFile:
                if finished:
                    raise _reading_error(path, EndOfFile("unexpected end of file")) from None
                return  # the end of the complete prefix of an unfinished file
            except (McapError, ValueError, struct.error) as exc:
                raise _reading_error(path, exc) from exc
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


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of a recording, by name (e.g. ``["catavs"]["version"]``)."""
    path = Path(path)
    finished = _check_file(path)
    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        reader = _reader(path, f, finished)
        try:
            for record in reader.iter_metadata():
                out[record.name] = dict(record.metadata)
        except EndOfFile:
            if finished:
                raise _reading_error(path, EndOfFile("unexpected end of file")) from None
        except (McapError, ValueError, struct.error) as exc:
            raise _reading_error(path, exc) from exc
    return out
