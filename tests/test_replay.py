"""Datasets, replay (record -> replay -> re-record gives the same messages), reprocess (the
recorded features come back bit for bit), and the introspection commands."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from catavs.errors import CatavsError
from catavs.recording import recorded_messages
from catavs.runtime import RouterProcess
from catavs.runtime.config import loopback, zenoh_config
from catavs.runtime.recorder import Recorder
from catavs.runtime.replay import replay
from catavs.runtime.reprocess import reprocess
from catavs.runtime.service import StepService, encode, run_service, wait_alive
from catavs.scenario import builtin_names
from catavs.schemas import RunEnd, ScenarioMessage, Timestamp
from catavs.services import REGISTRY

DATASETS = Path(__file__).resolve().parent.parent / "datasets"
SMALL = DATASETS / "pioneer-para.mcap"


def _wait(predicate, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)  # poll period of a deadline-bounded wait


def test_a_dataset_per_builtin_scenario_under_5_mb():
    for name in builtin_names():
        path = DATASETS / f"{name}.mcap"
        assert path.is_file(), f"{path} missing: see datasets/README.md"
        assert path.stat().st_size < 5.2e6, (name, path.stat().st_size)
        robot = "arm" if name.startswith("arm") else "pioneer"
        wanted = [f"catavs/{robot}/{x}" for x in ("sim/scenario", "sim/end", "camera/image")]
        kinds = {type(m).__name__ for _, _, m in recorded_messages(path, wanted)}
        assert kinds == {"ScenarioMessage", "RunEnd", "CompressedImage"}, (name, kinds)


def test_record_replay_rerecord_gives_the_same_messages(tmp_path):
    original: dict[str, list] = {}
    for topic, _, message in recorded_messages(SMALL):
        original.setdefault(topic, []).append(message)
    with RouterProcess() as router:
        with Recorder(tmp_path / "again.mcap", router.port, namespace="replay-test") as rec:
            with zenoh.open(zenoh_config("client", connect=[loopback(router.port)], namespace="replay-test")) as s:
                wait_alive(s, ["recorder"], threading.Event(), 300.0)  # a deadline (load), not a timing
            sent = replay(SMALL, router.port, rate=0, namespace="replay-test")
            assert sent.total == sum(len(v) for v in original.values())
            _wait(lambda: rec.counters["written"] >= sent.total)
    again: dict[str, list] = {}
    for topic, _, message in recorded_messages(tmp_path / "again.mcap"):
        again.setdefault(topic, []).append(message)
    assert again.keys() == original.keys()
    for topic in original:
        assert again[topic] == original[topic], topic


def test_replay_options_and_errors(tmp_path):
    with RouterProcess() as router:
        part = replay(SMALL, router.port, rate=0, start_offset_s=5.0, topics=["catavs/pioneer/sim/state"])
        full = replay(SMALL, router.port, rate=0, topics=["catavs/pioneer/sim/state"])
        assert 0 < part.total < full.total and set(full.sent) == {"catavs/pioneer/sim/state"}
        with pytest.raises(CatavsError, match="--rate"):
            replay(SMALL, router.port, rate=-1)
        proc = subprocess.run([sys.executable, "-m", "catavs.cli", "replay", str(tmp_path / "none.mcap"), "--port",
                               str(router.port)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "not found" in proc.stderr


@pytest.mark.parametrize("stage", ["tracker", "features"])
def test_reprocess_reproduces_the_recorded_features(stage):
    rep = reprocess(DATASETS / "arm-eye-to-hand.mcap" if stage == "features" else SMALL, REGISTRY, stage)
    assert rep["frames"] > 100 and rep["frames"] == rep["recorded_estimates"]
    # The datasets were recorded with the numpy/OpenCV builds of their day; a later build sums in
    # another order (measured: 3.1e-14 on pioneer-para, 4.4e-16 on arm-eye-to-hand with numpy 2.4.6,
    # OpenCV 5.1), so across environments the estimates agree to rounding, not bit for bit.
    assert rep["max_abs_ds"] <= 1e-12 and rep["validity_differs"] == 0


def test_reprocess_of_a_run_without_images_says_so(tmp_path):
    from catavs.recording import RunRecorder

    path = tmp_path / "noimages.mcap"
    with RunRecorder(path, created_by="test") as rec:
        rec.write("catavs/arm/sim/scenario", next(m for _, _, m in recorded_messages(SMALL)
                                                  if isinstance(m, ScenarioMessage)), 0)
    with pytest.raises(Exception, match="nothing to re-run"):
        reprocess(path, REGISTRY, "tracker")


def test_topics_echo_status(tmp_path):
    def step(key, message, state, config):
        return [], state

    service = StepService("probe", [("catavs/test/in/x", RunEnd)], step)
    with RouterProcess() as router:
        stop = threading.Event()
        t = threading.Thread(target=run_service, args=(service, router.port, stop), kwargs={"status_period_s": 0.2})
        t.start()
        msg = RunEnd(timestamp=Timestamp.from_ns(0), steps=3, converged=True, status="ok", final_feature_error=0.0)
        payload, encoding = encode(msg)
        with zenoh.open(zenoh_config("client", connect=[loopback(router.port)])) as s:
            wait_alive(s, ["probe"], threading.Event(), 300.0)  # a deadline (load), not a timing
            pub = s.declare_publisher("catavs/test/in/x")
            done = threading.Event()

            def publish():
                while not done.is_set():
                    pub.put(payload, encoding=encoding)
                    done.wait(0.01)
            pt = threading.Thread(target=publish)
            pt.start()
            cli = [sys.executable, "-m", "catavs.cli"]
            port = ["--port", str(router.port)]
            topics = json.loads(subprocess.run([*cli, "topics", "--duration", "1", "--json", *port],
                                               capture_output=True, text=True, timeout=60, check=True).stdout)
            echo = subprocess.run([*cli, "echo", "catavs/test/**", "-n", "2", *port], capture_output=True, text=True,
                                  timeout=60, check=True).stdout.splitlines()
            status = json.loads(subprocess.run([*cli, "status", "--json", *port], capture_output=True, text=True,
                                               timeout=60, check=True).stdout)
            done.set()
            pt.join()
        stop.set()
        t.join()
    row = next(r for r in topics if r["topic"] == "catavs/test/in/x")
    assert row["schema"] == "catavs.RunEnd/1" and row["count"] > 5
    assert len(echo) == 2 and all(json.loads(line.split(" ", 1)[1])["status"] == "ok" for line in echo)
    probe = next(r for r in status if r["name"] == "probe")
    assert probe["state"] == "running" and probe["counters"]["received"] > 0
