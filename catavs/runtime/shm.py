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

:func:`bench_shm_hop` measures one VGA hop (publisher session -> router -> subscriber session,
two clients of a router process on 127.0.0.1) with and without shared memory.
"""

from __future__ import annotations

import json
import queue
import threading
import time

import numpy as np
import zenoh
import zenoh.shm

from .config import free_port, loopback, zenoh_config
from .router import RouterProcess

__all__ = ["ShmPayloads", "bench_shm_hop", "router_json5", "shm_config"]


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


def _hop(port: int, shm: bool, frames: int, size: int) -> dict:
    data = np.random.default_rng(0).integers(0, 255, size, dtype=np.uint8).tobytes()
    got: queue.Queue = queue.Queue()
    with zenoh.open(shm_config("client", shm, connect=[loopback(port)])) as pub_s, \
            zenoh.open(shm_config("client", shm, connect=[loopback(port)])) as sub_s:
        sub = sub_s.declare_subscriber("catavs/bench/shm/image", zenoh.handlers.FifoChannel(16))

        def receive() -> None:  # own thread: the receipt time and whether SHM carried it
            while True:
                try:
                    s = sub.handler.recv()
                except zenoh.ZError:
                    return
                t = time.perf_counter_ns()
                shm_used = s.payload.as_shm() is not None
                b = s.payload.to_bytes()
                got.put((t, time.perf_counter_ns(), shm_used, len(b)))

        thread = threading.Thread(target=receive, daemon=True)
        thread.start()
        pub = pub_s.declare_publisher("catavs/bench/shm/image", congestion_control=zenoh.CongestionControl.BLOCK)
        pool = ShmPayloads(8 * size) if shm else None
        lat, copy_ms, used, sent_ms = [], [], 0, []
        for i in range(frames + 5):
            t0 = time.perf_counter_ns()
            pub.put(pool.payload(data) if pool else data)
            t1 = time.perf_counter_ns()
            try:
                t, t2, shm_used, n = got.get(timeout=10.0)
            except queue.Empty:
                break
            if i >= 5 and n == size:  # the first ones warm the routes up
                lat.append((t - t0) / 1e6)
                copy_ms.append((t2 - t) / 1e6)
                sent_ms.append((t1 - t0) / 1e6)
                used += shm_used
        sub.undeclare()
        thread.join(5.0)
    return {"frames": len(lat), "received_in_shm": used, "one_way_ms_p50": float(np.percentile(lat, 50)),
            "one_way_ms_p99": float(np.percentile(lat, 99)), "put_ms_p50": float(np.percentile(sent_ms, 50)),
            "copy_on_receipt_ms_p50": float(np.percentile(copy_ms, 50))}


def bench_shm_hop(frames: int = 200, width: int = 640, height: int = 480) -> dict:
    """One hop of a (width x height) mono image, with and without shared memory (router process
    on a free 127.0.0.1 port, shared memory enabled on it)."""
    out = {"bytes": width * height}
    port = free_port()
    with RouterProcess(port, config_json5=router_json5(port)) as router:
        out["tcp"] = _hop(router.port, False, frames, width * height)
        out["shm"] = _hop(router.port, True, frames, width * height)
    out["shm_over_tcp_p50"] = out["shm"]["one_way_ms_p50"] / out["tcp"]["one_way_ms_p50"]
    return out
