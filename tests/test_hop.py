"""The cost of one hop (issue 13): what the service framework does per message, kept to what is
needed. Ignored keys (``Service.ignored``) are counted, never decoded; the simulator ignores the
controller's features and depth it has no use for."""

from __future__ import annotations

import pytest
import zenoh
from zenoh_inbox import Inbox, running_service, status_when_received

from catavs.runtime import RouterProcess, Service, decode, encode, topic, zenoh_config
from catavs.schemas import FeaturesMessage, PoseInFrame, Timestamp

TIMEOUT_S = 20.0
BASE = topic("test", "hop", "x").rsplit("/", 1)[0]
USED, UNUSED, OUT = f"{BASE}/used", f"{BASE}/unused", topic("test", "hopout", "out")


def features(step: int) -> FeaturesMessage:
    return FeaturesMessage(timestamp=Timestamp.from_ns(step), step=step, s=[0.1, 0.2], s_star=[0.0, 0.0],
                           error=[0.1, 0.2], error_norm=0.2, valid=[True])


class Picky(Service):
    """Subscribes ``<base>/*`` for features, ignores ``<base>/unused``; records what it handled."""

    name = "picky"
    inputs = [(f"{BASE}/*", FeaturesMessage)]
    outputs = [OUT]
    ignored = [UNUSED]

    def __init__(self) -> None:
        self.seen: list[tuple[str, int]] = []

    def handle(self, key, message):
        self.seen.append((key, message.step))
        return [(OUT, message)]


@pytest.fixture(scope="module")
def router():
    with RouterProcess() as r:
        yield r


def test_ignored_keys_are_counted_not_decoded_and_the_rest_is_handled_in_order(router):
    ns, svc = "t_hop_ignored", Picky()
    with zenoh.open(zenoh_config("client", connect=[router.endpoint], namespace=ns)) as session:
        out = Inbox(session.declare_subscriber(OUT, zenoh.handlers.FifoChannel(256)), TIMEOUT_S)
        with running_service(session, svc, router.port, ns, TIMEOUT_S) as (status, result):
            pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in (USED, UNUSED)}
            garbage = [(b"{not json", "application/json;catavs.Features/1"),  # would be bad_json
                       encode(PoseInFrame(timestamp=Timestamp.from_ns(1), frame_id="w",  # would be wrong_schema
                                          pose={"position": {"x": 0, "y": 0, "z": 0},
                                                "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}))]
            for k in range(6):
                payload, enc = encode(features(k))
                pubs[USED].put(payload, encoding=enc)
                bad, bad_enc = garbage[k % 2] if k % 3 else encode(features(100 + k))  # valid ones too
                pubs[UNUSED].put(bad, encoding=bad_enc)
            answers = [decode(out.get().payload.to_bytes(), "application/json;catavs.Features/1", FeaturesMessage)
                       for _ in range(6)]
            final = status_when_received(status, 12)
    assert [a.step for a in answers] == list(range(6))
    assert svc.seen == [(USED, k) for k in range(6)]  # nothing of the ignored key reached handle
    assert final.counters["ignored"] == 6 and final.counters[f"ignored:{UNUSED}"] == 6
    assert final.counters["dropped"] == 0  # not decoded: neither bad_json nor wrong_schema
    assert result["ignored"] == 6


def test_the_simulator_ignores_the_controllers_features_and_depth():
    from catavs.services.simulator import SimulatorParams, SimulatorService

    for mode in ("lockstep", "realtime"):
        sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand", mode=mode))
        assert set(sim.ignored) == {sim.keys.controller_features, sim.keys.depth}
        assert sim.keys.controller_command not in sim.ignored and sim.keys.controller_status not in sim.ignored


def test_one_configurations_joint_frames_are_the_batched_paths_bit_for_bit():
    """The simulator's kinematics of one configuration (its own fast path) gives exactly the
    numbers of the batched path (lock-step runs must not change): random and awkward q."""
    import numpy as np

    from catavs.sim.arm import joint_frames, ur10

    arm = ur10()
    rng = np.random.default_rng(13)
    qs = np.concatenate([rng.uniform(-2 * np.pi, 2 * np.pi, (300, 6)),
                         np.zeros((1, 6)), np.full((1, 6), np.pi / 2), np.full((1, 6), -np.pi),
                         np.array([[0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0]]),  # the arm stretched up
                         rng.uniform(-1e-12, 1e-12, (5, 6))])
    batched = joint_frames(arm, qs)
    assert batched.shape == (len(qs), 7, 4, 4)
    for q, want in zip(qs, batched, strict=True):
        got = joint_frames(arm, q)
        assert got.shape == (7, 4, 4)
        assert np.array_equal(got, want)  # bit for bit, not to a tolerance


def test_hop_table_matches_each_receipt_to_the_latest_put_before_it(tmp_path):
    """Synthetic traces (ns): transit = receipt - the latest put of the same message before it
    (teach images share run step 0's stamp), decode/handle/publish/encode/put the differences."""
    import json

    from catavs.bench.hops import hop_table

    cam = [["put", "k/image", 0, "", 100, 1_000, 2_000],  # a teach image, stamp 0
           ["put", "k/image", 0, "", 50_000, 51_000, 53_000],  # run step 0's image, stamp 0 too
           ["put", "k/view", 7, "teach", 0, 10, 20]]  # teach phase: left out
    trk = [["recv", "k/image", 0, "", 3_000, 4_000, 9_000, 9_500],
           ["recv", "k/image", 0, "", 55_000, 57_000, 60_000, 61_000],
           ["recv", "k/other", 5, "run", 10, 20, 30, 40]]  # no put traced: transit unknown
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    (tmp_path / "tracker.json").write_text(json.dumps(trk))
    t = hop_table(tmp_path)
    img = t["received"]["tracker <- k/image"]
    assert img["transit"]["n"] == 2 and img["transit"]["p50_us"] == (2.0 + 4.0) / 2  # 3000-1000, 55000-51000
    assert img["decode"]["p50_us"] == 1.5 and img["handle"]["p50_us"] == 4.0 and img["publish"]["p50_us"] == 0.75
    assert t["received"]["tracker <- k/other"]["transit"] == {"n": 0, "p50_us": None, "p99_us": None}
    sent = t["sent"]["camera -> k/image"]
    assert sent["encode"]["n"] == 2 and sent["encode"]["p50_us"] == 0.95 and sent["put"]["p50_us"] == 1.5
    assert "camera -> k/view" not in t["sent"]


def test_a_service_writes_its_hop_trace_when_asked(router, tmp_path, monkeypatch):
    """CATAVS_HOP_TRACE set: the service's receipts and puts, one row each, in <dir>/<name>.json."""
    import json

    from catavs.runtime.service import HOP_TRACE_ENV

    monkeypatch.setenv(HOP_TRACE_ENV, str(tmp_path))
    ns, svc = "t_hop_trace", Picky()
    with zenoh.open(zenoh_config("client", connect=[router.endpoint], namespace=ns)) as session:
        out = Inbox(session.declare_subscriber(OUT, zenoh.handlers.FifoChannel(256)), TIMEOUT_S)
        with running_service(session, svc, router.port, ns, TIMEOUT_S):
            pub = session.declare_publisher(USED, congestion_control=zenoh.CongestionControl.BLOCK)
            for k in range(3):
                payload, enc = encode(features(k))
                pub.put(payload, encoding=enc)
                out.get()
    rows = json.loads((tmp_path / "picky.json").read_text())
    recv = [r for r in rows if r[0] == "recv"]
    puts = [r for r in rows if r[0] == "put"]
    assert [(r[1], r[2], r[3]) for r in recv] == [(USED, k, "run") for k in range(3)]  # stamp k ns, its phase
    assert [(r[1], r[2]) for r in puts] == [(OUT, k) for k in range(3)]
    for r in recv:
        assert r[4] <= r[5] <= r[6] <= r[7]  # received, decoded, handled, published
    for r in puts:
        assert r[4] <= r[5] <= r[6]  # encoding, put, put returned


def test_the_hop_trace_keeps_at_most_its_row_limit(tmp_path, monkeypatch):
    import json

    from catavs.runtime.service import HopTrace

    monkeypatch.setattr(HopTrace, "MAX_ROWS", 3)
    trace = HopTrace(tmp_path / "x.json")
    for k in range(5):
        trace.put("k", features(k), 1, 2, 3)
    trace.write()
    rows = json.loads((tmp_path / "x.json").read_text())
    assert [r[2] for r in rows] == [0, 1, 2] and trace.truncated == 2
