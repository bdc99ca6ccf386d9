"""Images in Zenoh's shared memory between processes on one host (eclipse-zenoh 1.x SHM API).

A publisher writes the payload into a buffer of an :class:`zenoh.shm.ShmProvider` (POSIX shared
memory) and puts ``ZBytes(buffer)``; with ``transport/shared_memory/enabled`` on the router and
both sessions (:func:`shm_config`), a subscriber on the same host receives a reference to that
buffer (``sample.payload.as_shm()`` is not None) instead of the bytes over TCP; a subscriber on
another host (or with shared memory off) receives the bytes as usual: the network path stays.

Copies: one on publishing (the encoded message into the shared buffer: the Python API writes a
``ZShmMut`` by slice assignment, it does not lend a writable buffer), and one on receipt
(``ZBytes.to_bytes()``: zenoh-python 1.10 gives no buffer-protocol view of a received payload,
SHM or not), so "no copy on receipt" is not reachable from Python with this API.

:func:`catavs.bench.shm.bench_shm_hop` measures one VGA hop with and without shared memory.
"""

from __future__ import annotations

import json

import zenoh
import zenoh.shm

from .config import loopback, zenoh_config

__all__ = ["ShmPayloads", "router_json5", "shm_config"]


def router_json5(port: int, enabled: bool = True) -> str:
    """A loopback router's config (as :func:`zenoh_config`: explicit endpoint, no scouting, no
    gossip) with shared memory ``enabled``."""
    return json.dumps({"mode": "router", "listen": {"endpoints": [loopback(port)]}, "connect": {"endpoints": []},
                       "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                       "transport": {"shared_memory": {"enabled": enabled}}})


def shm_config(mode: str, enabled: bool = True, **kwargs) -> zenoh.Config:
    """:func:`catavs.runtime.config.zenoh_config` with shared memory ``enabled`` (or off)."""
    config = zenoh_config(mode, **kwargs)
    config.insert_json5("transport/shared_memory/enabled", "true" if enabled else "false")
    return config


class ShmPayloads:
    """Payloads in a shared-memory pool of ``pool_bytes`` (allocation blocks, after garbage
    collection, when the pool is full: subscribers still hold the oldest buffers)."""

    def __init__(self, pool_bytes: int, block: bool = True) -> None:
        self.provider = zenoh.shm.ShmProvider.default_backend(int(pool_bytes))
        gc = zenoh.shm.GarbageCollect()
        self._policy = zenoh.shm.BlockOn(gc) if block else gc

    def payload(self, data: bytes) -> zenoh.ZBytes:
        """``data`` copied into a shared buffer, as the ZBytes to put (ZError if the pool is
        full and ``block`` is off)."""
        buf = self.provider.alloc(len(data), self._policy)
        buf[0:len(data)] = data
        return zenoh.ZBytes(buf)
