"""Recording stamps under a wall-clock step (issue 12, item 9): log times came from the wall
clock, so stepping it back 1 h made ``bag info`` report 3600 s and replay reorder the steps. Now
log times are the wall time at the recorder's start plus monotonic time since."""

from __future__ import annotations

import time

import zenoh

from catavs.recording import bag_info, read_metadata, read_run
from catavs.runtime import RouterProcess
from catavs.runtime.config import loopback, status_key, zenoh_config
from catavs.runtime.recorder import Recorder
from catavs.runtime.wire import decode, encode
from catavs.schemas import FrameInfo, ServiceStatus, Timestamp
from tests.zenoh_inbox import Inbox

TOPIC = "catavs/test/camera/frame"


def test_a_wall_clock_step_back_neither_reorders_nor_stretches(tmp_path, monkeypatch):
    out = tmp_path / "clock.mcap"
    real = time.time_ns
    step = [0]
    monkeypatch.setattr(time, "time_ns", lambda: real() - step[0])  # the recorder's wall clock
    with RouterProcess() as router, zenoh.open(zenoh_config("client", connect=[loopback(router.port)])) as s:
        statuses = Inbox(s.declare_subscriber(status_key("clock"), zenoh.handlers.FifoChannel(1000)), timeout_s=60)
        with Recorder(out, router.port, name="clock", status_period_s=0.05):
            statuses.get()  # running
            def written(n):
                return lambda x: decode(x.payload.to_bytes(), str(x.encoding), ServiceStatus).counters.get(
                    "written") == n

            for i in range(20):
                if i == 10:
                    statuses.wait_for(written(10))  # the first ten are stamped
                    step[0] = 3600 * 10**9  # then the wall clock jumps back one hour
                payload, enc = encode(FrameInfo(timestamp=Timestamp.from_ns(i), step=i, phase="run"))
                s.put(TOPIC, payload, encoding=enc)
            statuses.wait_for(written(20))
    times = [m.log_time_ns for m in read_run(out) if m.topic == TOPIC]
    steps = [m.data["step"] for m in read_run(out) if m.topic == TOPIC]
    assert steps == list(range(20)) and times == sorted(times)
    assert bag_info(out)["duration_s"] < 600  # not the hour the clock jumped
    meta = read_metadata(out)["catavs.recorder"]
    assert int(meta["end_wall_ns"]) < int(meta["start_wall_ns"])  # the wall clock's own story is kept
