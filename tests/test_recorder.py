"""The recorder on loopback: exact counts per topic, schemas, clean stop on SIGTERM, recovery after
SIGKILL, bag info, file splitting. Synchronisation is by liveliness and status samples with
timeouts, never by sleeps; no test asserts a duration."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
from collections import Counter
from pathlib import Path

import pytest
import zenoh
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from zenoh_inbox import Inbox as _Inbox

from catavs.errors import RecordingError
from catavs.recording import bag_info, bag_recover
from catavs.runtime import (
    Recorder,
    RouterProcess,
    control_key,
    decode,
    encode,
    live_key,
    run_recorder,
    status_key,
    zenoh_config,
)
from catavs.schemas import FeaturesMessage, PoseInFrame, Timestamp
from catavs.schemas.generate import schema_json
from catavs.schemas.runtime import MESSAGE_REGISTRY, RawImage, ServiceStatus

TIMEOUT_S = 15.0


def Inbox(subscriber):  # noqa: N802 - the shared helper with this module's timeout
    return _Inbox(subscriber, TIMEOUT_S)
N = 60  # messages per topic
FEATURES, POSE, IMAGE = "catavs/test/arm/features", "catavs/test/arm/pose", "catavs/test/cam/image"
UNKNOWN = "catavs/test/misc/thing"
KNOWN = {FEATURES: FeaturesMessage, POSE: PoseInFrame, IMAGE: RawImage}
N_UNKNOWN = 3


@pytest.fixture(scope="module")
def router():
    with RouterProcess() as r:
        yield r


def t_ns(k: int) -> int:
    return 1_700_000_000_000_000_000 + k * 33_000_000


def message(topic: str, k: int):
    ts = Timestamp.from_ns(t_ns(k))
    if topic == FEATURES:
        return FeaturesMessage(timestamp=ts, step=k, s=[0.1 * k, 0.2], s_star=[0.0, 0.0],
                               error=[0.1 * k, 0.2], error_norm=abs(0.1 * k) + 0.2, valid=[True])
    if topic == POSE:
        return PoseInFrame.model_validate({"timestamp": ts.model_dump(), "frame_id": "world", "pose": {
            "position": {"x": k, "y": 0.0, "z": 1.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}})
    return RawImage(timestamp=ts, frame_id="camera", width=8, height=4, encoding="mono8", step=8,
                    data=bytes((k + i) % 256 for i in range(32)))


class Session:
    """A client session in a namespace that watches one recorder's liveliness and status."""

    def __init__(self, router, namespace: str, name: str = "recorder") -> None:
        self.session = zenoh.open(zenoh_config("client", connect=[router.endpoint], namespace=namespace))
        self.live = Inbox(self.session.liveliness().declare_subscriber(
            live_key(name), zenoh.handlers.FifoChannel(16), history=True))
        self.status = Inbox(self.session.declare_subscriber(status_key(name),
                                                            zenoh.handlers.FifoChannel(1024)))
        self.sizes: list[int] = []

    def wait_alive(self) -> None:
        self.live.wait_for(lambda s: s.kind == zenoh.SampleKind.PUT)

    def publish_all(self) -> int:
        """N messages on each known topic, a few unknown and control ones; returns the recordable total."""
        pubs = {t: self.session.declare_publisher(t, congestion_control=zenoh.CongestionControl.BLOCK)
                for t in [*KNOWN, UNKNOWN, control_key("test", "cmd")]}
        for k in range(N):
            for t in KNOWN:
                payload, encoding = encode(message(t, k))
                self.sizes.append(len(payload))
                pubs[t].put(payload, encoding=encoding)
            if k < 5:  # never recorded
                payload, encoding = encode(message(FEATURES, k))
                pubs[control_key("test", "cmd")].put(payload, encoding=encoding)
        for k in range(N_UNKNOWN - 1):
            pubs[UNKNOWN].put(json.dumps({"k": k}).encode(), encoding="application/json;acme.Thing/1")
        pubs[UNKNOWN].put(b"\x00\x01raw", encoding=zenoh.Encoding.ZENOH_BYTES)
        return N * len(KNOWN) + N_UNKNOWN

    def wait_written(self, total: int) -> ServiceStatus:
        def status(s):
            return decode(s.payload.to_bytes(), str(s.encoding), ServiceStatus)
        return status(self.status.wait_for(lambda s: status(s).counters.get("written") == total))

    def close(self) -> None:
        self.session.close()


def read_all(path: Path) -> list:
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        assert reader.get_summary() is not None  # finished: summary and footer present
        return list(reader.iter_messages(log_time_order=False))


def check_recording(records: list, n_per_topic: int = N) -> None:
    counts = Counter(channel.topic for _, channel, _ in records)
    assert counts == {**{t: n_per_topic for t in KNOWN}, UNKNOWN: N_UNKNOWN}
    for schema, channel, msg in records:
        assert isinstance(msg.log_time, int) and isinstance(msg.publish_time, int)
        if channel.topic in KNOWN:
            cls = KNOWN[channel.topic]
            assert schema.name == cls.SCHEMA_NAME and schema.encoding == SchemaEncoding.JSONSchema
            assert json.loads(schema.data) == schema_json(cls)
            assert channel.message_encoding == MessageEncoding.JSON
            decoded = cls.model_validate_json(msg.data)
            assert msg.publish_time == decoded.timestamp.to_ns()  # the message's own timestamp
        else:
            assert schema.encoding == "" and schema.data == b""
            assert schema.name in ("acme.Thing", "")
            assert msg.publish_time == msg.log_time


def test_recorder_records_every_message_with_its_schema(router, tmp_path):
    path = tmp_path / "run.mcap"
    client = Session(router, "t_rec")
    try:
        with Recorder(path, router.port, namespace="t_rec", status_period_s=0.1) as recorder:
            client.wait_alive()
            total = client.publish_all()
            status = client.wait_written(total)
            assert recorder.counts == {**{t: N for t in KNOWN}, UNKNOWN: N_UNKNOWN}
        assert status.counters["unknown_schema"] == N_UNKNOWN
        assert status.counters["received"] == total
    finally:
        client.close()
    records = read_all(path)
    check_recording(records)
    assert not any("@" in channel.topic for _, channel, _ in records)
    assert set(KNOWN.values()) <= set(MESSAGE_REGISTRY.values())


def _spawn_recorder(path: Path, router, namespace: str, **options):
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(target=run_recorder, args=(str(path), router.port),
                       kwargs={"namespace": namespace, "status_period_s": 0.1, **options})
    proc.start()
    return proc


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_or_sigint_finishes_the_file_and_loses_nothing(router, tmp_path, signum):
    path = tmp_path / "term.mcap"
    ns = f"t_term{int(signum)}"
    client = Session(router, ns)
    proc = _spawn_recorder(path, router, ns)
    try:
        client.wait_alive()
        client.wait_written(client.publish_all())
        os.kill(proc.pid, signum)
        proc.join(TIMEOUT_S)
        assert proc.exitcode == 0
        client.live.wait_for(lambda s: s.kind == zenoh.SampleKind.DELETE)
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(TIMEOUT_S)
        client.close()
    check_recording(read_all(path))
    info = bag_info(path)
    assert info["finished"] is True
    assert info["messages"] == N * len(KNOWN) + N_UNKNOWN
    assert {t: v["count"] for t, v in info["topics"].items()} == {**{t: N for t in KNOWN}, UNKNOWN: 3}
    assert info["topics"][FEATURES]["schemas"] == ["catavs.Features"]
    assert info["duration_s"] == (info["end_ns"] - info["start_ns"]) / 1e9
    if info["duration_s"] > 0:
        assert info["topics"][POSE]["rate_hz"] == N / info["duration_s"]


def test_sigkill_then_recover_keeps_all_but_the_last_chunk(router, tmp_path):
    path, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    chunk_size = 4096
    client = Session(router, "t_kill")
    proc = _spawn_recorder(path, router, "t_kill", chunk_size=chunk_size, flush_period_s=None)
    try:
        client.wait_alive()
        total = client.publish_all()
        client.wait_written(total)
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(TIMEOUT_S)
        assert proc.exitcode == -signal.SIGKILL
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(TIMEOUT_S)
        client.close()
    with open(path, "rb") as f, pytest.raises(McapError):  # no footer: the indexed reader rejects it
        list(SeekingReader(f).iter_messages())
    assert bag_info(path)["finished"] is False
    result = bag_recover(path, fixed)
    record_size = 31 + min(client.sizes)  # message record: opcode, length, header, data
    in_one_chunk = chunk_size // record_size + 1
    assert total - in_one_chunk <= result["messages"] <= total
    assert result["src_finished"] is False
    records = read_all(fixed)
    assert len(records) == result["messages"]
    by_topic: dict[str, list[int]] = {}
    for _, channel, msg in records:
        by_topic.setdefault(channel.topic, []).append(msg.sequence)
    for seqs in by_topic.values():  # a prefix of each topic: nothing missing before the cut
        assert seqs == list(range(len(seqs)))
    info = bag_info(fixed)
    assert info["finished"] is True and info["messages"] == result["messages"]
    with pytest.raises(RecordingError, match="exists"):
        bag_recover(path, fixed)


def test_split_by_size(router, tmp_path):
    path = tmp_path / "split.mcap"
    client = Session(router, "t_split")
    try:
        with Recorder(path, router.port, namespace="t_split", chunk_size=1024, split_bytes=4096,
                      status_period_s=0.1) as recorder:
            client.wait_alive()
            client.wait_written(client.publish_all())
        assert len(recorder.files) > 1
        assert recorder.files[0].name == "split-000.mcap"
    finally:
        client.close()
    check_recording([r for p in recorder.files for r in read_all(p)])


@pytest.mark.parametrize("kind", ["missing", "text", "directory"])
def test_bag_tools_reject_bad_input_in_one_line(tmp_path, kind):
    path = tmp_path / "bad.mcap"
    if kind == "text":
        path.write_text("not an mcap file\n")
    elif kind == "directory":
        path.mkdir()
    for call in (lambda: bag_info(path), lambda: bag_recover(path, tmp_path / "out.mcap")):
        with pytest.raises(RecordingError) as info:
            call()
        assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert not (tmp_path / "out.mcap").exists()


def test_a_restarted_recorder_never_writes_over_or_continues_an_earlier_file(router, tmp_path):
    path = tmp_path / "base.mcap"
    names = []
    for split in (None, None, 4096, 4096):
        with Recorder(path, router.port, namespace="t_keep", split_bytes=split, keep_existing=True) as rec:
            pass
        names.append(rec.files[0].name)
    assert names == ["base.mcap", "base.1.mcap", "base.2-000.mcap", "base.3-000.mcap"]
