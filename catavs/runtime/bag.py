"""MCAP files of the runtime: a writer of already-encoded messages, ``info`` and ``recover``.

:class:`McapSink` writes messages whose bytes, schema and encodings are already known (what the
recorder receives, what a recovery copies) to a chunked, compressed MCAP file. It writes through an
unbuffered file descriptor, so every finished chunk reaches the operating system at once: a writer
killed without ``close()`` loses only the chunk in progress.

:func:`bag_info` summarises a recording (topics, schema names, counts, rates, start, end, duration);
:func:`bag_recover` rewrites a truncated recording (one left unfinished by a crash) into a valid
file holding every message up to its last complete chunk, read as :func:`catavs.recording.read_run`
recovers it. Both raise :class:`~catavs.errors.RecordingError` with one clear line on bad input.
Times are integer nanoseconds (``log_time`` of the messages).
"""

from __future__ import annotations

import errno
import os
import struct
from collections import defaultdict
from collections.abc import Iterator, Mapping
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from catavs import __version__
from catavs.errors import RecordingError
from catavs.recording import METADATA_NAME, _check_file, _check_index, _Limited, _scan

__all__ = ["McapSink", "bag_info", "bag_recover"]

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class _WriteThrough:
    """A binary output file without a user-space buffer (each write is an ``os.write``);
    :meth:`sync` makes what was written durable (fsync; a no-op on what cannot sync, e.g. a pipe)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self._synced = 0

    def sync(self) -> None:
        if self._pos != self._synced:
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
    is fsynced (a power loss keeps every chunk written before it). A write that fails (disk full,
    an unwritable device) raises RecordingError once with one line, sets ``error``, and makes the
    sink refuse every later write (the same RecordingError) and :meth:`close` only close the
    file: it stays readable up to its last complete chunk (:func:`catavs.recording.read_run`,
    :func:`bag_recover`).
    """

    def __init__(self, path: str | Path, *, created_by: str, chunk_size: int = 1024 * 1024,
                 compression: str = "zstd", metadata: Mapping[str, str] | None = None) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        self.path = Path(path)
        try:
            self._stream = _WriteThrough(self.path)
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


def _iter_raw(path: Path) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """(schema, channel, message) records of a recording in file order; an unfinished file is read
    linearly up to its last complete record (the chunk in progress is lost)."""
    finished = _check_file(path)
    try:
        with open(path, "rb") as f:
            scan = _scan(path, f)
            f.seek(0)
            if finished:
                reader = SeekingReader(f, validate_crcs=True)
                _check_index(path, reader, scan)
            else:
                reader = NonSeekingReader(_Limited(f, scan.end), validate_crcs=True)
            try:
                yield from reader.iter_messages(log_time_order=False)
            except EndOfFile:
                if finished:
                    raise RecordingError(f"cannot read recording {path}: unexpected end of file") from None
    except (McapError, ValueError, struct.error, MemoryError) as exc:
        raise RecordingError(f"cannot read recording {path}: {type(exc).__name__}: {exc}") from exc


def _zero_tail(path: Path) -> int:
    with open(path, "rb") as f:
        return _scan(path, f).zero_tail


def bag_info(path: str | Path) -> dict:
    """Summary of a recording: ``{path, finished, messages, start_ns, end_ns, duration_s, topics:
    {topic: {count, schemas, rate_hz}}}``; ``rate_hz`` is count / duration (None if duration is 0).

    Reads every message (unfinished files are read as far as they are complete; ``zero_tail_bytes``
    says how many zero bytes follow, as a power loss leaves). Hostile files are refused in bounded
    time and memory (RecordingError): claimed sizes are checked against the file, a chunk that would
    decompress past :data:`catavs.recording.MAX_CHUNK_BYTES` is never decompressed.
    """
    path = Path(path)
    finished = _check_file(path)
    counts: dict[str, int] = defaultdict(int)
    schemas: dict[str, set[str]] = defaultdict(set)
    start = end = None
    for schema, channel, message in _iter_raw(path):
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
    src_finished = _check_file(src)
    if dst.exists() and (dst.resolve() == src.resolve() or not overwrite):
        raise RecordingError(f"recover: {dst} exists; choose a new output file"
                             + ("" if dst.resolve() == src.resolve() else " or pass overwrite"))
    sink = McapSink(dst, created_by="catavs bag recover", metadata={"recovered_from": str(src)})
    try:
        for schema, channel, message in _iter_raw(src):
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
