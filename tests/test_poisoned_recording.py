"""Readers of recordings on a poisoned file (issue 12, item 6): one invalid body made ``replay``
die with a pydantic traceback; one non-JSON blob made ``reprocess`` and the demo's result reader
reject the whole file. Now the bad messages are skipped and counted, the good ones used."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from catavs.errors import RecordingError
from catavs.recording import McapSink, iter_records, pipeline_keys, recorded_messages
from catavs.recording.runs import result_from_recording
from catavs.runtime import RouterProcess
from catavs.runtime.replay import replay
from catavs.runtime.reprocess import reprocess
from catavs.services import REGISTRY

DATASETS = Path(__file__).resolve().parent.parent / "datasets"
SRC = DATASETS / "pioneer-para.mcap"
KEYS = pipeline_keys("pioneer")


def _poisoned(dst: Path) -> dict[str, int]:
    """A copy of SRC with, after the 10th camera image, an invalid body on the image topic, a
    non-JSON blob on the features topic and a too-deep JSON on the tracker's; returns the poison."""
    sink = McapSink(dst, created_by="test")
    images = 0
    try:
        for schema, channel, message in iter_records(SRC):
            sid = sink.schema(schema.name, schema.encoding, schema.data)
            cid = sink.channel(channel.topic, channel.message_encoding, sid, channel.metadata)
            t = int(message.log_time)
            sink.write(cid, channel.topic, message.data, t, int(message.publish_time))
            if channel.topic == KEYS.image:
                images += 1
                if images == 10:
                    sink.write(cid, channel.topic, b'{"timestamp": 3}', t, t)
            elif channel.topic == KEYS.estimate and images == 10:
                sink.write(cid, channel.topic, b"\xff\xfe not json", t, t)
            elif channel.topic == KEYS.sites and images == 10:
                sink.write(cid, channel.topic, b"[" * 100_000 + b"]" * 100_000, t, t)
    finally:
        sink.close()
    return {"invalid": 1, "not_json": 2}


def test_the_poison_breaks_a_strict_read(tmp_path):
    path = tmp_path / "poisoned.mcap"
    _poisoned(path)
    with pytest.raises(RecordingError):
        list(recorded_messages(path))  # without a counter: one clear error, not a traceback


def test_a_poisoned_recording_reprocesses_with_the_bad_messages_counted(tmp_path):
    path = tmp_path / "poisoned.mcap"
    poison = _poisoned(path)
    clean = reprocess(SRC, REGISTRY, "tracker")
    rep = reprocess(path, REGISTRY, "tracker")
    assert rep["skipped_bad_by_reason"] == poison
    assert rep["skipped_bad"] == 3 and clean["skipped_bad"] == 0
    drop = ("file", "skipped_bad", "skipped_bad_by_reason")
    assert {k: v for k, v in rep.items() if k not in drop} == {k: v for k, v in clean.items() if k not in drop}
    assert rep["frames"] == rep["recorded_estimates"] > 100


def test_a_poisoned_recording_gives_its_result(tmp_path):
    path = tmp_path / "poisoned.mcap"
    _poisoned(path)
    assert result_from_recording(path).summary() == result_from_recording(SRC).summary()


def test_a_poisoned_recording_replays(tmp_path):
    path = tmp_path / "poisoned.mcap"
    poison = _poisoned(path)
    with RouterProcess() as router:
        rep = replay(path, router.port, rate=0, namespace="poison-test")
        assert dict(rep.skipped_bad) == poison
        assert rep.total == sum(1 for _, _, m in recorded_messages(SRC) if m is not None)
        proc = subprocess.run([sys.executable, "-m", "catavs.cli", "replay", str(path), "--rate", "0", "--port",
                               str(router.port), "--namespace", "poison-test2"], capture_output=True, text=True,
                              timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "skipped 3 damaged" in proc.stdout
