"""RunRecorder and the readers: write then read, channel encodings, unfinished files, errors."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader

from catavs import __version__
from catavs.errors import RecordingError
from catavs.recording import (
    METADATA_NAME,
    RunMessage,
    RunRecorder,
    TruncatedRecordingWarning,
    read_messages,
    read_metadata,
    read_run,
    sim_topics,
)
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    FeaturesMessage,
    PoseInFrame,
    ScenarioMessage,
    Timestamp,
)
from catavs.schemas.generate import schema_json

DT_NS = 10_000_000  # 10 ms control period, simulation clock
ARM = sim_topics("arm")


def _scenario() -> ScenarioMessage:
    return ScenarioMessage(scenario_json=json.dumps({"name": "demo", "robot": "arm"}),
                           name="demo", catavs_version=__version__, seed=3, feature_mode="exact")


def _step_messages(k: int, rng: np.random.Generator) -> dict[str, object]:
    ts = Timestamp.from_ns(k * DT_NS)
    s = rng.normal(size=4)
    s_star = rng.normal(size=4)
    twist = rng.normal(scale=0.1, size=6)
    T = np.eye(4)
    T[:3, 3] = rng.normal(size=3)
    return {
        ARM.features: FeaturesMessage(
            timestamp=ts, step=k, s=s.tolist(), s_star=s_star.tolist(),
            error=(s - s_star).tolist(), error_norm=float(np.linalg.norm(s - s_star)),
            valid=[True, k % 2 == 0],
        ),
        ARM.command: ArmCommandMessage(
            timestamp=ts, step=k, frame="camera",
            **dict(zip(["v_x", "v_y", "v_z", "w_x", "w_y", "w_z"], twist.tolist(), strict=True)),
            **dict(zip(["applied_v_x", "applied_v_y", "applied_v_z", "applied_w_x",
                        "applied_w_y", "applied_w_z"], (0.5 * twist).tolist(), strict=True)),
            gain=0.5, saturated=bool(k % 3 == 0), rank=6 if k % 5 else 5,
            condition_number=None if k % 5 == 0 else 10.0 + k,
        ),
        ARM.pose: PoseInFrame.from_matrix(T, frame_id="world", time_ns=k * DT_NS),
        ARM.state: ArmStateMessage(
            timestamp=ts, step=k, joint_positions=rng.normal(size=6).tolist(),
            joint_velocities=rng.normal(size=6).tolist(),
            translation_error_m=abs(float(rng.normal())), rotation_error_deg=1.0,
        ),
    }


CLASSES = {ARM.scenario: ScenarioMessage, ARM.features: FeaturesMessage,
           ARM.command: ArmCommandMessage, ARM.pose: PoseInFrame, ARM.state: ArmStateMessage}


def _record(path, n_steps: int, **kwargs) -> dict[str, list]:
    """Record a run of n_steps; return what was written, per topic."""
    rng = np.random.default_rng(42)
    written: dict[str, list] = {ARM.scenario: [_scenario()]}
    with RunRecorder(path, created_by="tests", **kwargs) as rec:
        rec.write(ARM.scenario, written[ARM.scenario][0], log_time_ns=0)
        for k in range(n_steps):
            for topic, msg in _step_messages(k, rng).items():
                rec.write(topic, msg, log_time_ns=k * DT_NS, publish_time_ns=k * DT_NS + 1)
                written.setdefault(topic, []).append(msg)
        assert rec.counts == {topic: len(msgs) for topic, msgs in written.items()}
    return written


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_write_then_read_back_equal(tmp_path, compression):
    path = tmp_path / "run.mcap"
    written = _record(path, n_steps=25, compression=compression, chunk_size=4096)
    for topic, msgs in written.items():
        assert list(read_messages(path, topic, CLASSES[topic])) == msgs
    records = list(read_run(path))
    assert len(records) == sum(len(m) for m in written.values())
    assert all(isinstance(r, RunMessage) for r in records)
    assert all(type(r.log_time_ns) is int for r in records)
    assert [r.log_time_ns for r in records if r.topic == ARM.state] == [
        k * DT_NS for k in range(25)
    ]
    assert {r.topic: r.schema_name for r in records} == {
        topic: cls.SCHEMA_NAME for topic, cls in CLASSES.items()
    }
    only = list(read_run(path, topics=[ARM.command]))
    assert [r.data for r in only] == [json.loads(m.model_dump_json()) for m in written[ARM.command]]
    rank_deficient = only[0].data
    assert rank_deficient["rank"] == 5 and rank_deficient["condition_number"] is None


def test_channels_carry_jsonschema_and_json(tmp_path):
    path = tmp_path / "run.mcap"
    written = _record(path, n_steps=5)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        stats = summary.statistics
        assert stats is not None
        chunk_compressions = {c.compression for c in summary.chunk_indexes}
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(written)
        for topic, channel in channels.items():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert schema.name == CLASSES[topic].SCHEMA_NAME
            assert json.loads(schema.data) == schema_json(CLASSES[topic])
            assert channel.metadata == {"schema_version": "1"}
            assert stats.channel_message_counts[channel.id] == len(written[topic])
        f.seek(0)
        for _, _, message in make_reader(f).iter_messages(topics=[ARM.pose]):
            assert isinstance(message.log_time, int) and isinstance(message.publish_time, int)
            assert message.publish_time == message.log_time + 1
    assert chunk_compressions == {"zstd"}
    assert len({c.schema_id for c in channels.values()}) == len(channels)
    assert read_metadata(path)[METADATA_NAME] == {"version": __version__, "created_by": "tests"}


def test_publish_time_defaults_to_log_time_and_times_are_checked(tmp_path):
    path = tmp_path / "run.mcap"
    with RunRecorder(path) as rec:
        rec.write(ARM.scenario, _scenario(), log_time_ns=123)
        with pytest.raises(TypeError, match="int"):
            rec.write(ARM.scenario, _scenario(), log_time_ns=1.5)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match=">= 0|\\[0"):
            rec.write(ARM.scenario, _scenario(), log_time_ns=-1)
        with pytest.raises(TypeError, match="carries ScenarioMessage"):
            rec.write(ARM.scenario, PoseInFrame.from_matrix(np.eye(4), "world", 0), 5)
        assert rec.counts == {ARM.scenario: 1}
    with open(path, "rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages())
    assert message.log_time == message.publish_time == 123
    with pytest.raises(RuntimeError, match="not open"):
        rec.write(ARM.scenario, _scenario(), log_time_ns=0)


def test_recorder_finishes_the_file_on_exception(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(ZeroDivisionError), RunRecorder(path) as rec:
        rec.write(ARM.scenario, _scenario(), log_time_ns=0)
        _ = 1 / 0
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None  # finished: has a summary and footer
    assert list(read_messages(path, ARM.scenario, ScenarioMessage)) == [_scenario()]


def test_unfinished_file_is_recovered_up_to_last_complete_chunk(tmp_path):
    """A writer killed before finish(): the flushed chunks are recovered, with a warning."""
    path = tmp_path / "run.mcap"
    unfinished = tmp_path / "unfinished.mcap"
    torn = tmp_path / "torn.mcap"
    rng = np.random.default_rng(1)
    flushed = []
    with RunRecorder(path, chunk_size=1 << 20) as rec:  # big chunks: only flush() ends one
        for k in range(10):
            msg = _step_messages(k, rng)[ARM.state]
            rec.write(ARM.state, msg, log_time_ns=k * DT_NS)
            flushed.append(msg)
        rec.flush()
        shutil.copyfile(path, unfinished)  # what a crash right now leaves on disk
        for k in range(10, 20):
            rec.write(ARM.state, _step_messages(k, rng)[ARM.state], log_time_ns=k * DT_NS)
    size = unfinished.stat().st_size
    torn.write_bytes(path.read_bytes()[: size + 40])  # ... plus the head of the next chunk

    assert len(list(read_run(path))) == 20
    for broken in (unfinished, torn):
        with pytest.warns(TruncatedRecordingWarning, match="not finished"):
            recovered = list(read_messages(broken, ARM.state, ArmStateMessage))
        assert recovered == flushed
        with pytest.warns(TruncatedRecordingWarning):
            assert read_metadata(broken)[METADATA_NAME]["created_by"] == "catavs"


def test_missing_or_foreign_files_raise_recording_error(tmp_path):
    with pytest.raises(RecordingError, match="not found") as err:
        read_run(tmp_path / "nope.mcap")
    assert "\n" not in str(err.value)
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_run(text)
    with pytest.raises(RecordingError, match="not a file"):
        read_messages(tmp_path, ARM.scenario, ScenarioMessage)
    with pytest.raises(RecordingError, match="cannot create"):
        RunRecorder(tmp_path / "missing-dir" / "run.mcap").__enter__()


def test_read_messages_checks_schema_and_fields(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path, n_steps=2)
    with pytest.raises(RecordingError, match="schema 'catavs.Features'"):
        list(read_messages(path, ARM.features, ArmStateMessage))


def test_sim_topics():
    pioneer = sim_topics("pioneer")
    assert pioneer.as_dict() == {
        "scenario": "catavs/pioneer/sim/scenario",
        "features": "catavs/pioneer/controller/features",
        "command": "catavs/pioneer/sim/command",
        "pose": "catavs/pioneer/sim/pose",
        "state": "catavs/pioneer/sim/state",
    }
    assert ARM.scenario == "catavs/arm/sim/scenario" and ARM.features == "catavs/arm/controller/features"
    with pytest.raises(ValueError, match="arm, pioneer"):
        sim_topics("drone")


def test_non_finite_values_never_reach_a_recording():
    with pytest.raises(ValueError):
        PoseInFrame.from_matrix(np.full((4, 4), math.nan), "world", 0)
