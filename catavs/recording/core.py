"""The MCAP core of catavs recordings: a writer, a reader, ``info`` and ``recover``.

Knows nothing about message contents (the typed layer over our schemas is
:mod:`catavs.recording.typed`): schema and encoding travel with each channel.

:class:`McapSink` writes messages whose bytes, schema and encodings are already known (what the
recorder receives, what a recovery copies, what :class:`~catavs.recording.typed.RunRecorder`
encodes) to a chunked, compressed MCAP file. It writes through an unbuffered file descriptor, so
every finished chunk reaches the operating system at once (and, with ``durable``, the disk): a
writer killed without ``close()`` loses only the chunk in progress.

:func:`iter_records` reads the ``(schema, channel, message)`` records of a file in write order.
An unfinished file (the writer was killed before ``close()``) has no summary or footer; the
indexed reader rejects it, so it is read linearly up to its last complete record, yielding every
message of the chunks that reached the disk, with a :class:`TruncatedRecordingWarning`. The chunk
in progress when the writer died is lost. Hostile files are refused in bounded time and memory
(RecordingError): claimed sizes are checked against the file, a chunk that would decompress past
:data:`MAX_CHUNK_BYTES` is never decompressed.

:func:`bag_info` summarises a recording (topics, schema names, counts, rates, start, end,
duration); :func:`bag_recover` rewrites a truncated recording into a valid file holding every
message up to its last complete chunk. Everything raises :class:`~catavs.errors.RecordingError`
with one clear line on bad input.

Times are integer nanoseconds (``log_time`` / ``publish_time`` of the messages; which clock
assigns them is the writer's business, see :mod:`catavs.recording.typed` and
:mod:`catavs.runtime.recorder`).
"""

from __future__ import annotations

import errno
import io
import os
import struct
import warnings
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO, NamedTuple

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import McapReader, NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from catavs import __version__
from catavs.errors import RecordingError

__all__ = [
    "COMPRESSIONS",
    "MAX_CHUNK_BYTES",
    "METADATA_NAME",
    "McapSink",
    "TruncatedRecordingWarning",
    "bag_info",
    "bag_recover",
    "check_file",
    "iter_records",
    "read_metadata",
]

METADATA_NAME = "catavs"
"""Name of the MCAP metadata record every recording carries: ``{version, created_by, ...}``."""

COMPRESSIONS = ("zstd", "lz4", "none")
"""The chunk compressions a writer accepts."""

_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length
_FOOTER_RECORD_SIZE = _RECORD_HEADER.size + 8 + 8 + 4
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class TruncatedRecordingWarning(UserWarning):
    """A recording was not finished; it was read linearly up to its last complete record."""


# --- writing --------------------------------------------------------------------------------------


class _WriteThrough:
    """A binary output file without a user-space buffer (each write is an ``os.write``);
    :meth:`sync` makes what was written durable (fsync; a no-op on what cannot sync, e.g. a pipe)."""

    def __init__(self, path: Path, durable: bool = True) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._durable = durable
        self._pos = 0
        self._synced = 0

    def sync(self) -> None:
        if self._durable and self._pos != self._synced:
            try:
                os.fsync(self._fd)
            except OSError as exc:
                if exc.errno not in (errno.EINVAL, errno.EROFS):  # a device or pipe that cannot sync
                    raise
            self._synced = self._pos

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        os.close(self._fd)


class McapSink:
    """A chunked MCAP file of already-encoded messages; :meth:`close` finishes it.

    ``schema()`` and ``channel()`` register once per distinct argument set and return the id.
    ``size`` is the number of bytes written to disk so far (finished chunks); each finished chunk
    is fsynced unless ``durable`` is False (a power loss keeps every chunk written before it). A
    write that fails (disk full, an unwritable device) raises RecordingError once with one line,
    sets ``error``, and makes the sink refuse every later write (the same RecordingError) and
    :meth:`close` only close the file: it stays readable up to its last complete chunk (:func:`iter_records`,
    :func:`bag_recover`).
    """

    def __init__(self, path: str | Path, *, created_by: str, chunk_size: int = 1024 * 1024,
                 compression: str = "zstd", metadata: Mapping[str, str] | None = None,
                 durable: bool = True) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        self.path = Path(path)
        try:
            self._stream = _WriteThrough(self.path, durable)
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc.strerror}") from exc
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        try:
            self._writer.start(profile="", library=f"catavs/{__version__}; {LIBRARY_IDENTIFIER}")
            self._writer.add_metadata(METADATA_NAME, {**(metadata or {}), "version": __version__,
                                                      "created_by": created_by})
        except OSError as exc:
            self._stream.close()
            raise RecordingError(f"cannot write recording {self.path}: {exc.strerror or exc}") from None
        self._schemas: dict[tuple, int] = {}
        self._channels: dict[tuple, int] = {}
        self.counts: dict[str, int] = defaultdict(int)
        self.closed = False
        self.error: str | None = None

    def _failed(self, exc: OSError) -> RecordingError:
        self.error = f"cannot write recording {self.path}: {exc.strerror or exc}"
        return RecordingError(self.error)

    def _guard(self) -> None:
        if self.error is not None:
            raise RecordingError(self.error)

    @property
    def size(self) -> int:
        return self._stream.tell()

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self._schemas:
            self._guard()
            try:
                self._schemas[key] = self._writer.register_schema(name=name, encoding=encoding, data=data)
            except OSError as exc:
                raise self._failed(exc) from None
        return self._schemas[key]

    def channel(self, topic: str, message_encoding: str, schema_id: int,
                metadata: Mapping[str, str] | None = None) -> int:
        key = (topic, message_encoding, schema_id, tuple(sorted((metadata or {}).items())))
        if key not in self._channels:
            self._guard()
            try:
                self._channels[key] = self._writer.register_channel(
                    topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                    metadata=dict(metadata or {}))
            except OSError as exc:
                raise self._failed(exc) from None
        return self._channels[key]

    def write(self, channel_id: int, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int, sequence: int | None = None) -> None:
        self._guard()
        seq = self.counts[topic] if sequence is None else sequence
        try:
            self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=data,
                                     publish_time=publish_time_ns, sequence=seq % 2**32)
            self._stream.sync()  # a chunk was finished: make it durable
        except OSError as exc:
            raise self._failed(exc) from None
        self.counts[topic] += 1

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (e.g. the recorder's gaps, written before :meth:`close`)."""
        self._guard()
        try:
            self._writer.add_metadata(name, dict(data))
        except OSError as exc:
            raise self._failed(exc) from None

    def flush(self) -> None:
        """Write the chunk in progress (a smaller chunk; everything so far survives a crash)."""
        self._guard()
        try:
            self._writer.flush()
            self._stream.sync()
        except OSError as exc:
            raise self._failed(exc) from None

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it; idempotent. After a failed
        write only closes it (RecordingError if finishing fails now)."""
        if self.closed:
            return
        self.closed = True
        try:
            if self.error is None:
                self._writer.finish()
                self._stream.sync()
        except OSError as exc:
            raise self._failed(exc) from None
        finally:
            try:
                self._stream.close()
            except OSError:
                pass


# --- reading --------------------------------------------------------------------------------------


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


def check_file(path: str | Path) -> bool:
    """Check that ``path`` is an MCAP file (RecordingError: missing, not a file, bad magic bytes);
    return True if it was finished (has a footer)."""
    path = Path(path)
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


def _reader(path: Path, f: IO[bytes], finished: bool, warn: bool) -> McapReader:
    scan = _scan(path, f)
    f.seek(0)
    if finished:
        reader = SeekingReader(f, validate_crcs=True)
        try:
            _check_index(path, reader, scan)
        except (McapError, ValueError, struct.error, EndOfFile) as exc:
            raise _reading_error(path, exc) from exc
        return reader
    if not warn:
        return NonSeekingReader(_Limited(f, scan.end), validate_crcs=True)
    zeros = f"; it ends with {scan.zero_tail} zero bytes (a power loss?)" if scan.zero_tail else ""
    warnings.warn(
        TruncatedRecordingWarning(
            f"recording {path} was not finished (no footer); reading it linearly, "
            f"the chunk in progress when the writer stopped is lost{zeros}"
        ),
        stacklevel=4,
    )
    f.seek(0)
    return NonSeekingReader(_Limited(f, scan.end), validate_crcs=True)


def _reading_error(path: Path, exc: Exception) -> RecordingError:
    return RecordingError(f"cannot read recording {path}: {type(exc).__name__}: {exc}")


def iter_records(path: str | Path, topics: Iterable[str] | None = None, *,
                 warn: bool = True) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """The ``(schema, channel, message)`` records of a recording, in file (write) order.

    ``topics``, if given, keeps only those topics. The file is checked at the call (missing, not a
    file, not MCAP: RecordingError); damage found while reading also raises RecordingError. An
    unfinished file is read linearly up to its last complete record (see the module docstring),
    with a :class:`TruncatedRecordingWarning` unless ``warn`` is False.
    """
    path = Path(path)
    finished = check_file(path)
    wanted = None if topics is None else set(topics)
    return _iter_records(path, finished, wanted, warn)


def _iter_records(path: Path, finished: bool, topics: set[str] | None, warn: bool):
    with open(path, "rb") as f:
        reader = _reader(path, f, finished, warn)
        messages = reader.iter_messages(topics=topics, log_time_order=False)
        while True:
            try:
                record = next(messages)
            except StopIteration:
                return
            except EndOfFile:
                if finished:
                    raise _reading_error(path, EndOfFile("unexpected end of file")) from None
                return  # the end of the complete prefix of an unfinished file
            except (McapError, ValueError, struct.error, MemoryError) as exc:
                raise _reading_error(path, exc) from exc
            yield record


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of a recording, by name (e.g. ``["catavs"]["version"]``)."""
    path = Path(path)
    finished = check_file(path)
    out: dict[str, dict[str, str]] = {}
    with open(path, "rb") as f:
        reader = _reader(path, f, finished, warn=True)
        try:
            for record in reader.iter_metadata():
                out[record.name] = dict(record.metadata)
        except EndOfFile:
            if finished:
                raise _reading_error(path, EndOfFile("unexpected end of file")) from None
        except (McapError, ValueError, struct.error) as exc:
            raise _reading_error(path, exc) from exc
    return out


# --- info and recovery ----------------------------------------------------------------------------


def _zero_tail(path: Path) -> int:
    with open(path, "rb") as f:
        return _scan(path, f).zero_tail


def bag_info(path: str | Path) -> dict:
    """Summary of a recording: ``{path, finished, messages, start_ns, end_ns, duration_s, topics:
    {topic: {count, schemas, rate_hz}}}``; ``rate_hz`` is count / duration (None if duration is 0).

    Reads every message (unfinished files are read as far as they are complete; ``zero_tail_bytes``
    says how many zero bytes follow, as a power loss leaves). Hostile files are refused in bounded
    time and memory (RecordingError): claimed sizes are checked against the file, a chunk that would
    decompress past :data:`MAX_CHUNK_BYTES` is never decompressed.
    """
    path = Path(path)
    finished = check_file(path)
    counts: dict[str, int] = defaultdict(int)
    schemas: dict[str, set[str]] = defaultdict(set)
    start = end = None
    for schema, channel, message in iter_records(path, warn=False):
        counts[channel.topic] += 1
        schemas[channel.topic].add(schema.name if schema is not None else "")
        t = int(message.log_time)
        start = t if start is None else min(start, t)
        end = t if end is None else max(end, t)
    duration_s = (end - start) / 1e9 if start is not None else 0.0
    topics = {
        topic: {"count": n, "schemas": sorted(schemas[topic]),
                "rate_hz": n / duration_s if duration_s > 0 else None}
        for topic, n in sorted(counts.items())
    }
    return {"path": str(path), "finished": finished, "messages": sum(counts.values()),
            "start_ns": start, "end_ns": end, "duration_s": duration_s,
            "zero_tail_bytes": 0 if finished else _zero_tail(path), "topics": topics}


def bag_recover(src: str | Path, dst: str | Path, *, overwrite: bool = False) -> dict:
    """Rewrite ``src`` into a finished recording ``dst`` with every message up to the last complete
    chunk (schemas, channels, times and bytes preserved). Returns ``{src, dst, src_finished,
    messages, topics: {topic: count}}``."""
    src, dst = Path(src), Path(dst)
    src_finished = check_file(src)
    if dst.exists() and (dst.resolve() == src.resolve() or not overwrite):
        raise RecordingError(f"recover: {dst} exists; choose a new output file"
                             + ("" if dst.resolve() == src.resolve() else " or pass overwrite"))
    sink = McapSink(dst, created_by="catavs bag recover", metadata={"recovered_from": str(src)})
    try:
        for schema, channel, message in iter_records(src, warn=False):
            schema_id = 0 if schema is None else sink.schema(schema.name, schema.encoding, schema.data)
            channel_id = sink.channel(channel.topic, channel.message_encoding, schema_id, channel.metadata)
            sink.write(channel_id, channel.topic, message.data, int(message.log_time),
                       int(message.publish_time), sequence=int(message.sequence))
    except BaseException:
        sink.close()
        dst.unlink(missing_ok=True)  # no half-recovered output
        raise
    sink.close()
    return {"src": str(src), "dst": str(dst), "src_finished": src_finished,
            "messages": sum(sink.counts.values()), "topics": dict(sink.counts)}
