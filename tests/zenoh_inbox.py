"""Test helper shared by the runtime tests: a subscriber's samples moved to a queue by a thread,
so tests wait on them with timeouts (never on sleeps) and never work inside a Zenoh callback."""

from __future__ import annotations

import contextlib
import queue
import threading
import time

import zenoh


class Inbox:
    """Samples of a FIFO-channel subscriber, moved to a queue by a thread (waits with timeouts)."""

    def __init__(self, subscriber, timeout_s: float = 10.0) -> None:
        self.subscriber = subscriber
        self.timeout_s = timeout_s
        self.queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        while True:
            try:
                self.queue.put(self.subscriber.handler.recv())
            except zenoh.ZError:  # undeclared (session closed)
                return

    def get(self, timeout: float | None = None):
        return self.queue.get(timeout=self.timeout_s if timeout is None else timeout)

    def wait_for(self, predicate, timeout: float | None = None):
        """The first sample for which ``predicate(sample)`` holds (queue.Empty after timeout)."""
        deadline = time.monotonic() + (self.timeout_s if timeout is None else timeout)
        while True:
            sample = self.queue.get(timeout=max(0.0, deadline - time.monotonic()))
            if predicate(sample):
                return sample


@contextlib.contextmanager
def running_service(session, service, port: int, namespace: str, timeout_s: float = 10.0):
    """``service`` run by ``run_service`` in a thread (status every 0.1 s) on ``session``'s router
    ``port``, in ``namespace``; yields (status Inbox, result dict: run_service's return value once
    stopped) after the service's status says "running"; stops and joins it on exit."""
    from catavs.runtime import decode, run_service, status_key
    from catavs.schemas.runtime import ServiceStatus

    status = Inbox(session.declare_subscriber(status_key(service.name), zenoh.handlers.FifoChannel(256)), timeout_s)
    stop, result = threading.Event(), {}
    thread = threading.Thread(target=lambda: result.update(
        run_service(service, port, stop, namespace, status_period_s=0.1) or {}), daemon=True)
    thread.start()
    try:
        status.wait_for(lambda s: decode(s.payload.to_bytes(), str(s.encoding), ServiceStatus).state == "running")
        yield status, result
    finally:
        stop.set()
        thread.join(timeout_s)


def status_when_received(status: Inbox, n: int):
    """The first ServiceStatus on ``status`` whose ``received`` counter is ``n``."""
    from catavs.runtime import decode
    from catavs.schemas.runtime import ServiceStatus

    def done(s):
        return decode(s.payload.to_bytes(), str(s.encoding), ServiceStatus).counters.get("received", 0) == n
    last = status.wait_for(done)
    return decode(last.payload.to_bytes(), str(last.encoding), ServiceStatus)
