"""Test helper: what ``catavs.runtime.service._Runner.receive`` reads, without Zenoh: a channel
already holding every sample (what a busy service finds waiting), so what newest-wins skips does
not depend on when samples arrive, and a session whose publishers keep what is put."""

from __future__ import annotations

from collections import deque

import zenoh

from catavs.runtime import encode


class Sample:
    """A Zenoh sample as the receive loop reads it: key, payload and encoding of ``message``."""

    def __init__(self, key: str, message) -> None:
        body, self.encoding = encode(message)
        self.key_expr, self.payload = key, type("P", (), {"to_bytes": lambda _self: body})()


class Channel:
    """A FIFO channel already holding ``samples``; empty, ``recv`` ends the loop as an undeclared
    subscriber does."""

    def __init__(self, samples) -> None:
        self.samples = deque(samples)

    def recv(self):
        if not self.samples:
            raise zenoh.ZError("undeclared")
        return self.samples.popleft()

    def try_recv(self):
        return self.samples.popleft() if self.samples else None


class Session:
    """Publishers that keep what is put: ``put`` is [(key, payload, encoding)]."""

    def __init__(self) -> None:
        self.put = []

    def declare_publisher(self, key, **_):
        session = self

        class Pub:
            def put(self, payload, encoding=None):
                session.put.append((key, payload, str(encoding)))

        return Pub()
