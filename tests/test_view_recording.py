"""The viewer's transforms, scene, annotations and calibration in recordings: ``catavs sim --out``
(stamped from a wall-clock start with simulation offsets) and the runtime recorder with
``view=True``; every foxglove.* message validates against Foxglove's published JSON schemas."""

from __future__ import annotations

import time
from collections import Counter

import pytest
from test_view import DATASET, check_published

from catavs.recording import read_metadata, read_run, sim_topics
from catavs.recording.runs import write_run
from catavs.runner import simulate
from catavs.runtime.recorder import Recorder
from catavs.runtime.replay import replay
from catavs.runtime.router import RouterProcess
from catavs.scenario import load_scenario


def _short(name: str):
    sc = load_scenario(name)
    if sc.kind == "arm":
        return sc.model_copy(update={"control": sc.control.model_copy(update={"max_steps": 40})})
    return sc.model_copy(update={"distance_m": 0.4})


@pytest.mark.parametrize("name, robot", [("arm-eye-in-hand", "arm"), ("arm-eye-to-hand", "arm"),
                                         ("pioneer-para", "pioneer")])
def test_sim_out_has_the_view_and_wall_clock_stamps(tmp_path, name, robot):
    result = simulate(_short(name), "exact")
    path = tmp_path / "run.mcap"
    before = time.time_ns()
    counts = write_run(result, path)
    after = time.time_ns()
    n = result.t_s.size
    assert counts[f"catavs/{robot}/view/tf"] >= n
    assert counts[f"catavs/{robot}/view/scene"] >= n // 5
    assert counts[f"catavs/{robot}/view/calibration"] == 1
    start_ns = int(read_metadata(path)["catavs"]["start_ns"])
    assert before <= start_ns <= after
    records = list(read_run(path))
    for r in records:
        check_published(r.schema_name, r.data)
        if "timestamp" in r.data and r.topic == sim_topics(robot).features:
            ts = r.data["timestamp"]
            assert r.log_time_ns == start_ns + ts["sec"] * 1_000_000_000 + ts["nsec"]  # wall start + sim time
    frames = {(t["parent_frame_id"], t["child_frame_id"]) for r in records if r.topic.endswith("view/tf")
              for t in r.data["transforms"]}
    expected = {"arm-eye-in-hand": {("world", "base"), ("base", "flange"), ("flange", "camera"), ("world", "target")},
                "arm-eye-to-hand": {("world", "camera"), ("world", "base"), ("base", "flange"), ("flange", "target")},
                "pioneer-para": {("world", "base"), ("base", "camera")}}[name]
    assert expected <= frames


def test_sim_out_without_view_and_with_a_given_start(tmp_path):
    result = simulate(_short("pioneer-para"), "exact")
    counts = write_run(result, tmp_path / "p.mcap", start_ns=5_000_000_000, view=False)
    assert not any("/view/" in t for t in counts)
    times = [r.log_time_ns for r in read_run(tmp_path / "p.mcap")]
    assert min(times) == 5_000_000_000


@pytest.mark.slow
def test_runtime_recorder_view_and_no_duplicates_on_replay(tmp_path):
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with RouterProcess() as router:
        with Recorder(first, router.port, view=True, namespace="v1"):
            time.sleep(0.5)
            replay(DATASET, router.port, rate=0, namespace="v1")
            time.sleep(1.0)
        with Recorder(second, router.port, view=True, namespace="v2"):
            time.sleep(0.5)
            replay(first, router.port, rate=0, namespace="v2")  # a recording that has the view topics
            time.sleep(1.0)
    a = Counter(r.topic for r in read_run(first))
    b = Counter(r.topic for r in read_run(second))
    view_topics = {f"catavs/arm/view/{t}" for t in ("tf", "scene", "annotations", "calibration")}
    assert view_topics <= set(a)
    assert a["catavs/arm/view/annotations"] == a["catavs/arm/controller/features"]
    for r in read_run(first, topics=view_topics):
        check_published(r.schema_name, r.data)
    for topic in view_topics:  # recorded as replayed, not derived a second time
        assert b[topic] == a[topic]


def test_log_lines_become_foxglove_log_messages():
    import json as _json
    import logging
    import queue

    import zenoh

    from catavs.runtime.config import loopback, zenoh_config
    from catavs.runtime.logbridge import log_bridge, log_key

    got: queue.Queue = queue.Queue()
    with RouterProcess() as router:
        config = zenoh_config("client", connect=[loopback(router.port)], namespace="logs")
        with zenoh.open(config) as session:
            sub = session.declare_subscriber(log_key("probe"), zenoh.handlers.FifoChannel(16))
            with log_bridge("probe", router.port, namespace="logs"):
                time.sleep(0.3)
                logging.getLogger("catavs.test").warning("dropped %d messages", 3)
                logging.getLogger("catavs.test").debug("not sent: below INFO")
            sample = sub.handler.recv()
            got.put((str(sample.encoding), sample.payload.to_bytes()))
    encoding, payload = got.get(timeout=5)
    assert "foxglove.Log" in encoding
    data = _json.loads(payload)
    check_published("foxglove.Log", data)
    assert data["message"] == "dropped 3 messages" and data["level"] == 3 and data["name"] == "probe"
    assert data["file"].endswith("test_view_recording.py") and data["line"] > 0
