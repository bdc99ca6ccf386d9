"""The two-host link traced stage by stage (catavs.bench.chain), the capture-to-command figure of
``catavs bench faults`` (from the robot's black box), and the deployment's camera taking the newest
View (a render slower than the driver's period never queues views). No network needed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from catavs.bench.chain import frame_chain
from catavs.bench.faults import capture_to_command
from catavs.deploy.example import example_manifest, write_manifest
from catavs.deploy.manifest import load_manifest, service_params
from catavs.recording.typed import RunMessage
from catavs.services.camera import CameraParams, CameraService

K = "catavs/arm"


CHAIN_KEYS = [("camera", "/sim/view", "/camera/image"), ("tracker", "/camera/image", "/tracker/sites"),
              ("features", "/tracker/sites", "/features/s"), ("controller-arm", "/features/s", "/controller/command")]


def _traces(stamps: list[int], base: int = 1_000_000) -> dict[str, list]:
    """Hop traces of a chain where each frame's stamps are 1000 + k ns, 2000 + k ns, ... apart
    (frame k), so every stage of frame k differs and frame 1 is every stage's median."""
    rows: dict[str, list] = {n: [] for n in ("simulator", "camera", "tracker", "features", "controller-arm")}
    for k, stamp in enumerate(stamps):
        ts = list(base + k * 10_000_000 + np.cumsum([(i + 1) * 1000 + k for i in range(40)]))
        ts.reverse()
        tick = ts.pop
        rows["simulator"].append(["put", f"{K}/sim/view", stamp, "run", tick(), tick(), tick()])
        for name, into, out in CHAIN_KEYS:
            t_recv, t_dec, t_hand = tick(), tick(), tick()
            t_enc, t_put, t_done, t_pub = tick(), tick(), tick(), tick()
            rows[name].append(["recv", f"{K}{into}", stamp, "run" if into != "/camera/image" else "", t_recv, t_dec,
                               t_hand, t_pub])
            rows[name].append(["put", f"{K}{out}", stamp, "", t_enc, t_put, t_done])
        rows["simulator"].append(["recv", f"{K}/controller/command", stamp, "", tick(), tick(), tick(), tick()])
    return {n: [[int(x) if isinstance(x, np.integer) else x for x in r] for r in v] for n, v in rows.items()}


def _write(tmp_path, rows):
    for name, r in rows.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(r), encoding="utf-8")


def test_the_chain_joins_the_services_traces_by_frame_and_adds_up(tmp_path):
    rows = _traces([100, 200, 300])
    _write(tmp_path, rows)
    out = frame_chain(tmp_path)
    assert out["frames"] == 3
    st = out["stages"]
    assert list(st) == ["view.transit", "camera.handle", "camera.publish", "image.transit", "tracker.decode",
                        "tracker.handle", "tracker.publish", "sites.transit", "features.decode", "features.handle",
                        "features.publish", "s.transit", "controller.decode", "controller.handle",
                        "controller.publish", "command.transit", "driver.decode", "total", "view_to_command"]
    # frame 1 (the median of three): recomputed from its rows
    cam_recv = rows["camera"][0 * 2 + 2][4:]  # frame 1's recv row (two rows per frame)
    view_put = rows["simulator"][2][5]  # the put call's start
    sim_recv = rows["simulator"][3][4:]
    assert st["view.transit"]["p50_us"] == pytest.approx((cam_recv[0] - view_put) / 1e3)
    assert st["camera.handle"]["p50_us"] == pytest.approx((cam_recv[2] - cam_recv[1]) / 1e3)
    assert st["total"]["p50_us"] == pytest.approx((sim_recv[1] - cam_recv[2]) / 1e3)
    assert st["view_to_command"]["p50_us"] == pytest.approx((sim_recv[1] - view_put) / 1e3)
    # the stages after the camera's handle partition the total (frame 1 is every stage's median)
    after = [s for s in st if s not in ("view.transit", "camera.handle", "total", "view_to_command")]
    assert sum(st[s]["p50_us"] for s in after) == pytest.approx(st["total"]["p50_us"], rel=1e-9)


def test_a_hop_handed_within_a_process_group_has_no_publish_and_still_adds_up(tmp_path):
    """Composed (catavs.runtime.compose): the tracker hands its sites to the features, and those
    their s to the controller, before putting them (the command is put first, the sites last);
    the chain takes the hand-off as the hop. Times in ns, one frame."""
    stamp = 100
    rows = {"simulator": [["put", f"{K}/sim/view", stamp, "run", 500, 510, 520],
                          ["recv", f"{K}/controller/command", stamp, "", 5500, 5510, 5520, 5530]],
            "camera": [["recv", f"{K}/sim/view", stamp, "run", 1000, 1010, 2000, 2100],
                       ["put", f"{K}/camera/image", stamp, "", 2010, 2020, 2030]],
            "tracker": [["recv", f"{K}/camera/image", stamp, "", 3000, 3010, 4000, 6100],
                        ["put", f"{K}/tracker/sites", stamp, "", 5990, 6000, 6010]],
            "features": [["recv", f"{K}/tracker/sites", stamp, "", 4050, 4050, 4500, 5700],
                         ["put", f"{K}/features/s", stamp, "", 5590, 5600, 5610]],
            "controller-arm": [["recv", f"{K}/features/s", stamp, "", 4550, 4550, 5000, 5100],
                               ["put", f"{K}/controller/command", stamp, "", 5010, 5020, 5030]]}
    _write(tmp_path, rows)
    out = frame_chain(tmp_path)
    assert out["frames"] == 1 and out["handed"] == ["s", "sites"]
    st = {k: v["p50_us"] * 1e3 for k, v in out["stages"].items()}
    assert st == pytest.approx({
        "view.transit": 490, "camera.handle": 990, "camera.publish": 20, "image.transit": 980, "tracker.decode": 10,
        "tracker.handle": 990, "tracker.publish": 0, "sites.transit": 50, "features.decode": 0,
        "features.handle": 450, "features.publish": 0, "s.transit": 50, "controller.decode": 0,
        "controller.handle": 450, "controller.publish": 20, "command.transit": 480, "driver.decode": 10,
        "total": 3510, "view_to_command": 5000})
    after = [s for s in st if s not in ("view.transit", "camera.handle", "total", "view_to_command")]
    assert sum(st[s] for s in after) == pytest.approx(st["total"])


def test_frames_the_tracker_dropped_and_other_phases_are_left_out(tmp_path):
    rows = _traces([100, 200, 300])
    rows["tracker"] = [r for r in rows["tracker"] if r[2] != 200]  # frame 200 superseded at the tracker
    rows["features"] = [r for r in rows["features"] if r[2] != 200]
    rows["controller-arm"] = [r for r in rows["controller-arm"] if r[2] != 200]
    rows["simulator"] = [r for r in rows["simulator"] if not (r[0] == "recv" and r[2] == 200)]
    for r in rows["simulator"]:  # frame 300 a teach frame: not a run frame
        if r[2] == 300 and r[0] == "put":
            r[3] = "teach"
    _write(tmp_path, rows)
    assert frame_chain(tmp_path)["frames"] == 1


def test_no_trace_no_frames(tmp_path):
    out = frame_chain(tmp_path)
    assert out == {"frames": 0, "handed": [], "stages": {}}


def test_capture_to_command_is_the_black_boxs_receive_time_against_the_capture_stamp():
    t0 = 1_000_000_000
    msgs = [RunMessage(f"{K}/controller/command", "x", t0 + 3_000_000 * (i + 1), {"capture_ns": t0}) for i in range(5)]
    msgs.append(RunMessage(f"{K}/controller/command", "x", 5, {"capture_ns": None}))  # a hold: no frame
    msgs.append(RunMessage(f"{K}/sim/command", "x", 9_000_000_000, {"capture_ns": 1}))  # not a command received
    out = capture_to_command(msgs)
    assert out["n"] == 5 and out["p50_ms"] == pytest.approx(9.0) and out["max_ms"] == pytest.approx(15.0)


def test_the_deployments_camera_renders_the_newest_view(tmp_path):
    mf, _ = load_manifest(write_manifest(tmp_path, example_manifest(), certs=False))
    entry = next(e for e in mf.hosts["robot"].services if e.service == "camera")
    params = service_params(mf, "robot", entry)
    assert params["newest_view"] is True
    cam = CameraService(CameraParams.model_validate({k: v for k, v in params.items()}))
    assert list(cam.newest_only) == [cam.keys.view]
    # lock-step (the default) keeps every view: results identical to before
    assert CameraService(CameraParams(scenario=params["scenario"])).newest_only == ()


def test_a_phase_whose_first_views_were_superseded_still_starts_the_tracker_afresh():
    """newest_view: the camera may render a run's step 7 first (steps 0-6 superseded). It then
    sends the calibration as for a phase's first frame, and the tracker initialises from that
    frame's offer (not from the teach frame's lines, at another pose): every line found."""
    import numpy as np

    from catavs.pipeline.arm import arm_task
    from catavs.schemas import Timestamp, View
    from catavs.schemas.sim import pose_from_matrix
    from catavs.services.features import FeaturesParams, FeaturesService
    from catavs.services.tracker import TrackerParams, TrackerService

    cam = CameraService(CameraParams(scenario="arm-eye-in-hand", format="jpeg", init_every_frame=True,
                                     newest_view=True))
    trk = TrackerService(TrackerParams(scenario="arm-eye-in-hand"))
    fea = FeaturesService(FeaturesParams(scenario="arm-eye-in-hand"))
    task = arm_task(cam.scenario)

    def frame(step: int, phase: str, T: np.ndarray):
        view = View(timestamp=Timestamp.from_ns(step * 16_666_667), step=step, phase=phase,
                    T_camera_scene=pose_from_matrix(T))
        out = cam.handle(cam.keys.view, view)
        keys = [k for k, _ in out]
        msgs = dict(out)
        assert trk.handle(cam.keys.frame, msgs[cam.keys.frame]) == []
        (key, sites), = trk.handle(cam.keys.image, msgs[cam.keys.image])
        (_, est), = fea.handle(key, sites)
        return keys, est

    keys, est = frame(0, "teach", task.T_c_o_star)
    assert cam.keys.camera_info in keys and all(est.valid)
    keys, est = frame(1, "teach", task.T_c_o_star)
    assert cam.keys.camera_info not in keys
    T_c_o0 = np.linalg.inv(task.T_w_c0) @ task.T_w_o0
    keys, est = frame(7, "run", T_c_o0)  # the run's first rendered view
    assert cam.keys.camera_info in keys
    assert all(est.valid), "the tracker kept the teach frame's lines at the run's pose"


def test_teach_views_are_never_superseded_run_views_are():
    """The runtime asks ``Service.supersedable`` before skipping a newest-only sample; the camera's
    answer (a teach View never gives way, a run View does) on a service whose channel already
    holds eleven messages (the real receive loop, ``_Runner.receive``, fed without Zenoh): every
    teach one handled in order, of the run ones the newest."""
    from fake_channel import Channel, Sample, Session

    from catavs.runtime import Service, topic
    from catavs.runtime.service import _Runner
    from catavs.schemas import FrameInfo, Timestamp

    key = topic("test", "sup", "view")

    class Busy(Service):
        name = "busy"
        inputs = [(key, FrameInfo)]
        newest_only = [key]
        supersedable = CameraService.supersedable

        def __init__(self) -> None:
            self.seen = []

        def handle(self, k, message):
            self.seen.append((message.phase, message.step))
            return []

    svc = Busy()
    runner = _Runner(svc, Session())
    runner.receive(Channel([Sample(key, FrameInfo(timestamp=Timestamp.from_ns(step), step=step,
                                                  phase="teach" if step <= 5 else "run")) for step in range(11)]),
                   (FrameInfo,))
    assert svc.seen == [("teach", s) for s in range(6)] + [("run", 10)]
    assert runner.counters["superseded"] == 4 and runner.counters["received"] == 11


def test_a_failed_latency_run_is_reported_and_the_others_kept(monkeypatch, tmp_path):
    from catavs.bench import faults
    from catavs.errors import CatavsError

    calls = []

    def fake(pair, d, variant, seconds, fps, hop_trace=False):
        tls = variant.get("link", "tls") == "tls"
        calls.append(tls)
        if not tls and len(calls) == 2:
            raise CatavsError("bench faults: the TCP latency run in x commanded no frame")
        ms = 10.0 if tls else 12.0
        return {"frame_to_command_p50_ms": ms, "frame_to_command_p99_ms": 2 * ms,
                "capture_to_command": {"p50_ms": ms / 2, "p99_ms": ms}}

    monkeypatch.setattr(faults, "_latency_run", fake)
    said = []
    out = faults._latency_runs(None, tmp_path, said.append, (8.0, 60.0), 2, False)
    assert calls == [True, False, True, False]
    assert out["runs"]["tcp"][0] == {"error": "bench faults: the TCP latency run in x commanded no frame"}
    assert out["p50_ms"] == {"tls": 10.0, "tcp": 12.0} and out["p99_ms"]["tcp"] == 24.0
    assert out["tls_over_tcp_p50"] == pytest.approx(10.0 / 12.0)
    assert out["capture_to_command_p50_ms"] == {"tls": 5.0, "tcp": 6.0}
    assert out["capture_to_command_p99_ms"] == {"tls": 10.0, "tcp": 12.0}
    assert any("commanded no frame" in s for s in said)


def test_named_variants_are_run_alternately_and_keyed_by_their_spec(monkeypatch, tmp_path):
    from catavs.bench import faults

    calls = []

    def fake(pair, d, variant, seconds, fps, hop_trace=False):
        calls.append((d.name, variant))
        ms = 8.0 if variant.get("compose") == "yes" else 11.0
        return {"frame_to_command_p50_ms": ms, "frame_to_command_p99_ms": 2 * ms,
                "capture_to_command": {"p50_ms": ms / 2, "p99_ms": ms}}

    monkeypatch.setattr(faults, "_latency_run", fake)
    variants = {s: faults.parse_variant(s) for s in ("format=jpeg", "format=jpeg,compose=yes")}
    out = faults._latency_runs(None, tmp_path, lambda _: None, (8.0, 60.0), 2, False, variants)
    assert [c[1].get("compose") for c in calls] == [None, "yes", None, "yes"]
    assert len({c[0] for c in calls}) == 4  # a folder per run
    assert out["p50_ms"] == {"format=jpeg": 11.0, "format=jpeg,compose=yes": 8.0}
    assert out["variants"] == variants and out["tls_over_tcp_p50"] is None
