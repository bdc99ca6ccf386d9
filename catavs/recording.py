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


MAX_CHUNK_BYTES = 128 * 1024 * 1024
"""The largest decompressed chunk a reader accepts (ours are 1 MB; a chunk that claims more, or
whose compressed frame says it holds more, is refused before anything is decompressed)."""

_CHUNK_HEAD = struct.Struct("<QQQI")  # message start time, end time, uncompressed size, CRC


class _Scan(NamedTuple):
    """What a walk over the top-level records of an MCAP file found."""

    end: int  # end of the last complete record (where a linear read of an unfinished file stops)
    zero_tail: int  # bytes from ``end`` to the end of the file when they are all zeros (a power loss), else 0
    chunks: frozenset[int]  # offsets of the chunk records


def _all_zero(f: IO[bytes], start: int, size: int, block: int = 1 << 20) -> bool:
    f.seek(start)
    while start < size:
        data = f.read(min(block, size - start))
        if not data or data.count(0) != len(data):
            return False
        start += len(data)
    return True


def _check_chunk(path: Path, f: IO[bytes], offset: int, length: int) -> None:
    """RecordingError when the chunk record at ``offset`` would decompress to more than
    :data:`MAX_CHUNK_BYTES` (its own claim, or its compressed frame's)."""
    head = f.read(_CHUNK_HEAD.size + 4)
    if len(head) < _CHUNK_HEAD.size + 4:
        return
    _, _, claimed, _ = _CHUNK_HEAD.unpack_from(head)
    (n,) = struct.unpack_from("<I", head, _CHUNK_HEAD.size)
    where = f"cannot read recording {path}: the chunk at byte {offset}"
    if claimed > MAX_CHUNK_BYTES:
        raise RecordingError(f"{where} claims {claimed} bytes uncompressed (more than the {MAX_CHUNK_BYTES >> 20} MB "
                             "limit): refused, a damaged or hostile file")
    if n > min(64, length):
        raise RecordingError(f"{where} names a compression of {n} bytes: a damaged file")
    compression = f.read(n)
    records = f.read(8)
    frame = f.read(32)
    content = None
    try:
        if compression == b"zstd":
            import zstandard

            content = zstandard.frame_content_size(frame)
        elif compression == b"lz4":
            import lz4.frame

            content = lz4.frame.get_frame_info(frame).get("content_size") or None
            if content is None and len(records) == 8:
                raise RecordingError(f"{where} is an lz4 frame without a content size: refused (its size is unbounded)")
    except (ImportError, RuntimeError, ValueError):  # not a frame: the reader's CRC check reports it
        return
    except Exception as exc:  # noqa: BLE001  (zstandard.ZstdError and lz4's errors: a damaged frame)
        if isinstance(exc, RecordingError):
            raise
        return
    if content is not None and content > MAX_CHUNK_BYTES:
        raise RecordingError(f"{where} decompresses to {content} bytes (more than the {MAX_CHUNK_BYTES >> 20} MB "
                             "limit): refused, a decompression bomb")


def _scan(path: Path, f: IO[bytes]) -> _Scan:
    """Walk the top-level records: where the complete ones end, whether a zero-filled tail follows
    (detected in one fast pass, not parsed record by record), and every chunk checked against
    :data:`MAX_CHUNK_BYTES` (RecordingError) before any is decompressed. A record never claims more
    than the file holds: one that does ends the walk."""
    size = f.seek(0, io.SEEK_END)
    end = len(_MAGIC)
    chunks = set()
    while end + _RECORD_HEADER.size <= size:
        f.seek(end)
        opcode, length = _RECORD_HEADER.unpack(f.read(_RECORD_HEADER.size))
        if opcode == 0:  # not a record: zeros (a power loss) or garbage
            break
        record_end = end + _RECORD_HEADER.size + length
        if record_end > size:
            break
        if opcode == Opcode.CHUNK:
            _check_chunk(path, f, end, length)
            chunks.add(end)
        end = record_end
    zero_tail = size - end if size > end and _all_zero(f, end, size) else 0
    return _Scan(end, zero_tail, frozenset(chunks))


def _check_index(path: Path, reader: SeekingReader, scan: _Scan) -> None:
    """RecordingError when the summary points at a chunk that is not a chunk record of the file."""
    summary = reader.get_summary()
    if summary is None:
        return
    for index in summary.chunk_indexes:
        if index.chunk_start_offset not in scan.chunks:
            raise RecordingError(f"cannot read recording {path}: its index points at a chunk at byte "
                                 f"{index.chunk_start_offset} that is not one (a damaged or hostile file)")


def _reader(path: Path, f: IO[bytes], finished: bool) -> McapReader:
    scan = _scan(path, f)
    f.seek(0)
    if finished:
        reader = SeekingReader(f, validate_crcs=True)
        try:
            _check_index(path, reader, scan)
        except (McapError, ValueError, struct.error, EndOfFile) as exc:
            raise _reading_error(path, exc) from exc
        return reader
    zeros = f"; it ends with {scan.zero_tail} zero bytes (a power loss?)" if scan.zero_tail else ""
    warnings.warn(
        TruncatedRecordingWarning(
            f"recording {path} was not finished (no footer); reading it linearly, "
            f"the chunk in progress when the writer stopped is lost{zeros}"
        ),
        stacklevel=3,
    )
    f.seek(0)
    return NonSeekingReader(_Limited(f, scan.end), validate_crcs=True)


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
            except (McapError, ValueError, struct.error, MemoryError) as exc:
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
