"""The recorder under faults (issue 12, items 4 and 8): frozen by SIGSTOP under a flood of VGA
images it stalled the producers for seconds and did not report the loss; on a full disk it
logged 10 errors, its status thread died and it exited with a traceback. Now the router drops
what the frozen recorder cannot take (producers are not held), every gap is counted per topic
exactly (status, return value, the file's metadata), and a full disk is one line and a file
readable up to its last complete chunk."""

from __future__ import annotations

import json
import os
import random
import resource
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import zenoh

from catavs.recording import read_metadata, read_run
from catavs.runtime import RouterProcess
from catavs.runtime.config import loopback, status_key, zenoh_config
from catavs.runtime.recorder import recorder_zid
from catavs.runtime.wire import decode, encode
from catavs.schemas import RawImage, ServiceStatus, Timestamp
from tests.zenoh_inbox import Inbox

TOPIC = "catavs/test/camera/image"


def _image(i: int, w: int = 640, h: int = 480) -> RawImage:
    return RawImage(timestamp=Timestamp.from_ns(i), frame_id="camera", width=w, height=h, encoding="rgb8",
                    step=3 * w, data=random.Random(i).randbytes(3 * w * h))  # noise: zstd cannot shrink it


def _recorder(port: int, out: Path, *extra: str, preexec=None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "catavs.cli", "service", "recorder", "--port", str(port), "--name", "rec",
           "--set", f"out={json.dumps(str(out))}", *extra]
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, preexec_fn=preexec)


def _wait_alive(session, name: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(f"catavs/@live/{name}", timeout=1.0)):
            return
        time.sleep(0.1)  # poll interval of a deadline-bounded wait
    raise AssertionError(f"{name} not alive")


def _status(sample) -> ServiceStatus:
    return decode(sample.payload.to_bytes(), str(sample.encoding), ServiceStatus)


@pytest.mark.slow
def test_a_frozen_recorder_never_holds_the_producers_and_counts_every_gap(tmp_path):
    out = tmp_path / "frozen.mcap"
    port = None
    with RouterProcess(recorder_zids=[recorder_zid("rec", 0)]) as router:
        port = router.port
        rec = _recorder(port, out, "--set", f"zid={json.dumps(recorder_zid('rec', 0))}", "--set", "never_block=true")
        try:
            with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as session:
                _wait_alive(session, "rec")
                statuses = Inbox(session.declare_subscriber(status_key("rec"), zenoh.handlers.FifoChannel(1000)),
                                 timeout_s=120)
                pub = session.declare_publisher(TOPIC, congestion_control=zenoh.CongestionControl.BLOCK)
                status_pub = session.declare_publisher(status_key("camera"))
                frames = [encode(_image(i)) for i in range(8)]
                blocked, sent = [], 0

                def burst(n: int) -> None:
                    nonlocal sent
                    for _ in range(n):
                        payload, enc = frames[sent % len(frames)]
                        t = time.monotonic()
                        pub.put(payload, encoding=enc)
                        blocked.append(time.monotonic() - t)
                        sent += 1
                        time.sleep(0.01)  # 100 images/s

                burst(50)
                os.kill(rec.pid, signal.SIGSTOP)
                try:
                    burst(1000)  # 10 s frozen (the attack)
                finally:
                    os.kill(rec.pid, signal.SIGCONT)
                burst(50)
                counters = {"published": sent, f"published:{TOPIC}": sent}
                payload, enc = encode(ServiceStatus(name="camera", counters=counters, state="stopped"))
                status_pub.put(payload, encoding=enc)
                statuses.wait_for(lambda s: _status(s).counters.get("received", -1) >= 50
                                  and _status(s).counters.get(f"gap:{TOPIC}", -1) >= 0, timeout=120)
                rec.send_signal(signal.SIGTERM)
                err = rec.communicate(timeout=120)[1]
                assert rec.returncode == 0, err
                final = _status(statuses.wait_for(lambda s: _status(s).state == "stopped", timeout=60))
        finally:
            if rec.poll() is None:
                os.kill(rec.pid, signal.SIGCONT)
                rec.kill()
    written = sum(1 for m in read_run(out) if m.topic == TOPIC)
    assert 50 <= written < sent  # frozen for 5 s: images were lost...
    gap = sent - written
    assert final.counters[f"gap:{TOPIC}"] == gap  # ...and counted exactly
    meta = read_metadata(out)["catavs.recorder"]
    assert json.loads(meta["gaps"]) == {TOPIC: gap} and int(meta["gap_total"]) == gap
    ordered = sorted(blocked)
    print(f"recorder SIGSTOP 10 s at 100 VGA images/s: {sent} sent, {written} recorded, gap {gap} counted; "
          f"put median {ordered[len(ordered) // 2] * 1e3:.1f} ms, "
          f"p99 {ordered[int(0.99 * len(ordered))] * 1e3:.0f} ms, longest {ordered[-1] * 1e3:.0f} ms")
    # never held for seconds (was 4.8 s): the frozen recorder is not waited for; a put is held for less than a frame
    # period (10 ms) but for the scheduler's pauses of a loaded machine (the longest one bounded, not the typical one)
    assert ordered[len(ordered) // 2] < 0.010 and ordered[-1] < 1.0


def test_disk_full_at_the_start_is_one_line(tmp_path):
    with RouterProcess() as router:
        proc = subprocess.run([sys.executable, "-m", "catavs.cli", "service", "recorder", "--port", str(router.port),
                               "--set", 'out="/dev/full"'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.strip().splitlines() if " INFO " not in line]  # not the service's log
    assert len(lines) == 1 and "No space left on device" in lines[0], proc.stderr


def test_sim_out_dev_full_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "sim", "pioneer-para", "--features", "exact", "--out",
                           "/dev/full"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and "No space left on device" in proc.stderr.strip().splitlines()[-1]


def _limit_file_size() -> None:  # the child's files stop growing at 64 kB (EFBIG: a full disk)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))


@pytest.mark.slow
def test_a_disk_that_fills_up_mid_run_is_one_line_and_a_readable_file(tmp_path):
    out = tmp_path / "full.mcap"
    n = 300
    with RouterProcess() as router:
        # only the test's topic: the recorder's own log lines (foxglove.Log on catavs/log/rec, its "File too large"
        # line among them) would be received and counted too (received == n + 1; the cause of the merge's failure)
        rec = _recorder(router.port, out, "--set", "chunk_kb=4", "--set", f"key_expr={json.dumps(TOPIC)}",
                        preexec=_limit_file_size)
        try:
            with zenoh.open(zenoh_config("client", connect=[loopback(router.port)])) as session:
                _wait_alive(session, "rec")
                statuses = Inbox(session.declare_subscriber(status_key("rec"), zenoh.handlers.FifoChannel(1000)),
                                 timeout_s=120)
                pub = session.declare_publisher(TOPIC, congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(n):
                    payload, enc = encode(_image(i, 16, 16))
                    pub.put(payload, encoding=enc)
                st = _status(statuses.wait_for(lambda s: _status(s).counters.get("received", 0) == n))
                assert st.state.startswith("failed: ") and "File too large" in st.state
                assert st.counters["written"] + st.counters["lost"] == n and st.counters["lost"] > 0
                rec.send_signal(signal.SIGTERM)
                err = rec.communicate(timeout=120)[1]
        finally:
            if rec.poll() is None:
                rec.kill()
    assert rec.returncode == 0, err
    assert "Traceback" not in err
    # one error line (the service's closing INFO summary of its counters repeats the error: not counted)
    assert len([line for line in err.splitlines() if "File too large" in line and " INFO " not in line]) == 1, err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = [m for m in read_run(out) if m.topic == TOPIC]
    assert 0 < len(got) < n
    assert [m.data["timestamp"]["nsec"] for m in got] == list(range(len(got)))  # the complete chunks, in order
