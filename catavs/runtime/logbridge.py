"""Services' log lines as ``foxglove.Log`` messages on ``catavs/log/<service>``, so recordings and
the live view carry them (Foxglove's Log panel shows them).

:class:`ZenohLogHandler` is a :class:`logging.Handler` that only puts each record in a bounded
queue (a record may be emitted from a Zenoh callback, where Zenoh must not be called); its own
thread publishes them with its own session. ``timestamp`` is the record's wall-clock time (UNIX);
``name`` the service; ``file``, ``line`` where it was logged. A full queue drops the record and
counts it (``dropped``). :func:`log_bridge` installs one on the root logger for a ``with`` block.
"""

from __future__ import annotations

import logging
import queue
import threading
from contextlib import contextmanager

import zenoh

from catavs.schemas import Timestamp
from catavs.schemas.runtime import Log, LogLevel

from .config import loopback, zenoh_config
from .wire import encode

__all__ = ["ZenohLogHandler", "log_bridge", "log_key", "log_message"]

_LEVELS = {logging.DEBUG: LogLevel.DEBUG, logging.INFO: LogLevel.INFO, logging.WARNING: LogLevel.WARNING,
           logging.ERROR: LogLevel.ERROR, logging.CRITICAL: LogLevel.FATAL}


def log_key(service: str) -> str:
    """``catavs/log/<service>``."""
    return f"catavs/log/{service}"


def log_message(record: logging.LogRecord, service: str) -> Log:
    """The ``foxglove.Log`` of a log record."""
    level = _LEVELS.get(record.levelno, LogLevel.UNKNOWN)
    return Log(timestamp=Timestamp.from_ns(int(record.created * 1e9)), level=level, message=record.getMessage(),
               name=service, file=record.pathname or "", line=max(0, int(record.lineno or 0)))


class ZenohLogHandler(logging.Handler):
    """Publishes log records as foxglove.Log on ``catavs/log/<service>`` (see the module docstring)."""

    def __init__(self, service: str, config: zenoh.Config, level: int = logging.INFO, capacity: int = 1000) -> None:
        super().__init__(level)
        self.service, self.dropped = service, 0
        self._queue: queue.Queue = queue.Queue(capacity)
        self._session = zenoh.open(config)
        self._pub = self._session.declare_publisher(log_key(service))
        self._thread = threading.Thread(target=self._run, name=f"{service}-log", daemon=True)
        self._thread.start()

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._queue.put_nowait(log_message(record, self.service))
        except queue.Full:
            self.dropped += 1
        except Exception:  # a record that cannot be formatted: logging's own error path
            self.handleError(record)

    def _run(self) -> None:
        while True:
            message = self._queue.get()
            if message is None:
                return
            payload, encoding = encode(message)
            self._pub.put(payload, encoding=encoding)

    def close(self) -> None:
        """Publish what is queued, then close the session."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout=5.0)
        self._session.close()
        super().close()


@contextmanager
def log_bridge(service: str, port: int, namespace: str | None = None, config: zenoh.Config | None = None,
               level: int = logging.INFO):
    """Send the process's log records (``level`` and up) as foxglove.Log for the ``with`` block."""
    config = config if config is not None else zenoh_config("client", connect=[loopback(port)], namespace=namespace)
    handler = ZenohLogHandler(service, config, level)
    root = logging.getLogger()
    previous = root.level
    stderr = None
    if not root.handlers:  # keep what logging's last resort printed (WARNING and up, on stderr)
        stderr = logging.StreamHandler()
        stderr.setLevel(logging.WARNING)
        root.addHandler(stderr)
    root.addHandler(handler)
    if root.level > level or root.level == logging.NOTSET:
        root.setLevel(level)
    try:
        yield handler
    finally:
        root.removeHandler(handler)
        if stderr is not None:
            root.removeHandler(stderr)
        root.setLevel(previous)
        handler.close()
