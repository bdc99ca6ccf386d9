"""Images through Zenoh shared memory between sessions on one host: the subscriber gets the same
bytes, through shared memory when both ends have it on, over TCP when the subscriber has it off
(the network path kept); a service's image outputs go through a pool, and fall back to bytes
(counted) when the pool is full."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh

from catavs.runtime import service as service_mod
from catavs.runtime.config import free_port, loopback
from catavs.runtime.router import RouterProcess
from catavs.runtime.shm import ShmPayloads, router_json5, shm_config
from catavs.runtime.wire import decode, encode
from catavs.schemas import RawImage, Timestamp


@pytest.fixture(scope="module")
def router():
    port = free_port()
    with RouterProcess(port, config_json5=router_json5(port)) as r:
        yield r


def _image(w=640, h=480, seed=0) -> RawImage:
    data = np.random.default_rng(seed).integers(0, 255, (h, w), dtype=np.uint8).tobytes()
    return RawImage(timestamp=Timestamp.from_ns(1), frame_id="camera", width=w, height=h, encoding="mono8", step=w,
                    data=data)


@pytest.mark.parametrize("sub_shm", [True, False], ids=["shm", "tcp"])
def test_an_image_in_shared_memory_arrives_intact(router, sub_shm):
    msg = _image()
    payload, enc = encode(msg)
    pool = ShmPayloads(8 * len(payload))
    with zenoh.open(shm_config("client", True, connect=[loopback(router.port)])) as a, \
            zenoh.open(shm_config("client", sub_shm, connect=[loopback(router.port)])) as b:
        sub = b.declare_subscriber("catavs/t/shm/image", zenoh.handlers.FifoChannel(8))
        pub = a.declare_publisher("catavs/t/shm/image", congestion_control=zenoh.CongestionControl.BLOCK)
        got = None
        deadline = time.monotonic() + 60.0
        # put again until the subscription has reached the publisher's side: a put made before it
        # is dropped, so a blocking recv() after it waited forever (the hang seen after test_replay)
        while got is None and time.monotonic() < deadline:
            pub.put(pool.payload(payload), encoding=enc)
            time.sleep(0.02)  # retry interval of a deadline-bounded wait
            got = sub.handler.try_recv()
        assert got is not None
        assert (got.payload.as_shm() is not None) == sub_shm
        assert decode(got.payload.to_bytes(), str(got.encoding), RawImage) == msg
        sub.undeclare()


def test_a_full_pool_falls_back_to_bytes_and_counts_it(monkeypatch):
    class Svc(service_mod.Service):
        name = "cam"
        outputs = ["catavs/t/shm/out"]

    class Pub:
        def __init__(self):
            self.sent = []

        def put(self, payload, encoding=None):
            self.sent.append(payload)

    monkeypatch.setattr(service_mod, "SHM_POOL_BYTES", 1 << 20)  # room for 3 VGA frames
    runner = service_mod._Runner.__new__(service_mod._Runner)
    runner.service, runner.counters, runner._shm = Svc(), service_mod.Counter(), None
    pub = Pub()
    runner.publishers = {"catavs/t/shm/out": pub}
    held = []
    for i in range(6):
        runner.publish([("catavs/t/shm/out", _image(seed=i))])
        held.append(pub.sent[-1])  # a subscriber still holding every buffer
    kinds = [isinstance(p, zenoh.ZBytes) for p in pub.sent]
    assert kinds[0] and not kinds[-1]
    assert runner.counters["shm_fallback"] == kinds.count(False) >= 1
    small = RawImage(timestamp=Timestamp.from_ns(1), frame_id="c", width=4, height=1, encoding="mono8", step=4,
                     data=b"abcd")
    runner.publish([("catavs/t/shm/out", small)])
    assert isinstance(pub.sent[-1], bytes)  # small payloads go as bytes
