"""``catavs bench shm``: one VGA image hop (publisher session -> router -> subscriber session, two
clients of a router process on 127.0.0.1) with and without Zenoh shared memory
(:mod:`catavs.runtime.shm`): one-way latency p50/p99, the put and the copy on receipt.
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np
import zenoh

from catavs.bench.stats import percentile
from catavs.runtime.config import free_port, loopback
from catavs.runtime.router import RouterProcess
from catavs.runtime.shm import ShmPayloads, router_json5, shm_config

__all__ = ["bench_shm_hop"]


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
    return {"frames": len(lat), "received_in_shm": used, "one_way_ms_p50": percentile(lat, 50),
            "one_way_ms_p99": percentile(lat, 99), "put_ms_p50": percentile(sent_ms, 50),
            "copy_on_receipt_ms_p50": percentile(copy_ms, 50)}


def bench_shm_hop(frames: int = 200, width: int = 640, height: int = 480) -> dict:
    """One hop of a (width x height) mono image, with and without shared memory (router process
    on a free 127.0.0.1 port, shared memory enabled on it)."""
    out = {"bytes": width * height}
    port = free_port()
    with RouterProcess(port, config_json5=router_json5(port)) as router:
        out["tcp"] = _hop(router.port, False, frames, width * height)
        out["shm"] = _hop(router.port, True, frames, width * height)
    shm_ms, tcp_ms = out["shm"]["one_way_ms_p50"], out["tcp"]["one_way_ms_p50"]
    out["shm_over_tcp_p50"] = shm_ms / tcp_ms if shm_ms is not None and tcp_ms else None
    return out
