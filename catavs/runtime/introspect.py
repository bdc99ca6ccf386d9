"""What is on the router: topics seen (with schema, count, rate), messages of a key, rates, live
services (liveliness tokens) and their last status. Used by ``catavs topics|echo|hz|status``.

Everything listens through a FIFO channel drained here (no work in Zenoh callbacks) for a bounded
time; nothing is published.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import zenoh

from catavs.schemas import ServiceStatus

from .config import ROOT, loopback, zenoh_config
from .wire import BINARY, DecodeError, decode, parse_encoding

__all__ = ["Sample", "live_services", "samples", "summarise_topics"]


@dataclass(frozen=True)
class Sample:
    key: str
    encoding: str
    payload: bytes
    t: float  # time.monotonic() at receipt

    @property
    def schema(self) -> str:
        return parse_encoding(self.encoding)[1] or "?"

    def text(self, max_chars: int = 2000) -> str:
        """The message as one line of JSON; a binary image's header, with its data's byte count."""
        mime, _ = parse_encoding(self.encoding)
        if mime == BINARY and len(self.payload) >= 4:
            n = int.from_bytes(self.payload[:4], "little")
            head = self.payload[4:4 + n].decode("utf-8", "replace")
            return f"{head[:-1]}, \"data\": \"<{len(self.payload) - 4 - n} bytes>\"}}"
        try:
            return json.dumps(json.loads(self.payload), separators=(",", ":"))[:max_chars]
        except (ValueError, UnicodeDecodeError):
            return f"<{len(self.payload)} bytes, {self.encoding}>"


def _session(port: int, namespace: str | None):
    return zenoh.open(zenoh_config("client", connect=[loopback(port)], namespace=namespace))


def samples(port: int, key_expr: str, duration_s: float | None, namespace: str | None = None,
            count: int | None = None, stop: Callable[[], bool] | None = None) -> Iterator[Sample]:
    """Samples of ``key_expr`` for ``duration_s`` (None: until ``count`` or ``stop()``)."""
    with _session(port, namespace) as session:
        sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(4096))
        end = None if duration_s is None else time.monotonic() + duration_s
        n = 0
        try:
            while (end is None or time.monotonic() < end) and (count is None or n < count):
                if stop is not None and stop():
                    return
                sample = sub.handler.try_recv()
                if sample is None:
                    time.sleep(0.002)  # poll period of a bounded listen
                    continue
                n += 1
                yield Sample(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes(), time.monotonic())
        finally:
            sub.undeclare()


def summarise_topics(received: list[Sample], duration_s: float) -> list[dict]:
    """Per key: schema, count, rate (Hz) and mean size (bytes) over ``duration_s``."""
    by: dict[str, list[Sample]] = {}
    for s in received:
        by.setdefault(s.key, []).append(s)
    return [{"topic": k, "schema": v[-1].schema, "count": len(v), "rate_hz": len(v) / duration_s,
             "mean_bytes": sum(len(s.payload) for s in v) / len(v)} for k, v in sorted(by.items())]


def live_services(port: int, namespace: str | None = None, listen_s: float = 1.5) -> list[dict]:
    """Services holding a liveliness token, with the counters of their last status (heard for
    ``listen_s``)."""
    with _session(port, namespace) as session:
        alive = sorted(str(r.ok.key_expr).rsplit("/", 1)[-1]
                       for r in session.liveliness().get(f"{ROOT}/@live/*", timeout=2.0) if r.ok is not None)
    status: dict[str, ServiceStatus] = {}
    for s in samples(port, f"{ROOT}/@control/status/*", listen_s, namespace):
        try:
            st = decode(s.payload, s.encoding, ServiceStatus)
        except DecodeError:
            continue
        status[st.name] = st
    return [{"name": n, "state": status[n].state if n in status else "?",
             "counters": dict(status[n].counters) if n in status else {},
             "figures": dict(status[n].figures) if n in status else {}} for n in alive]
