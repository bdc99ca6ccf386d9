"""``catavs bench loop`` and ``catavs bench record``: figures for the README (never asserted).

loop: a scenario through the distributed services (lock-step), watched by an observer client:
frame-to-command latency per step (arrival of the step's image at the observer to arrival of its
command: tracker, features and controller plus two hops), the loop's rate, and each service's
resident memory over the run; then the same stages in one process (render, track, features,
control, plant) for the same number of steps: per-step cost and rate, and the ratio.

record: a recorder process (``catavs service recorder``) fed VGA mono images (binary wire form)
at rising rates, plus a 100 Hz small-message topic: published vs recorded, throughput, the
recorder's peak memory; then the file replayed as fast as possible.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from catavs.scenario import ArmScenario, cameras, load_scenario
from catavs.schemas import RawImage, RunEnd, Timestamp

from .config import free_port, loopback, zenoh_config
from .keys import pipeline_keys
from .launch import default_launch
from .router import RouterProcess, wait_for_router
from .run import run_launch
from .wire import encode

__all__ = ["bench_loop", "bench_record"]


def _rss_mb(pid: int, field: str = "VmRSS") -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _pct(x: list[float], q: float) -> float | None:
    return float(np.percentile(x, q)) if x else None


def bench_loop(scenario: str = "arm-eye-in-hand", max_steps: int | None = None, during_extra=None) -> dict:
    sc = load_scenario(scenario)
    robot = "arm" if isinstance(sc, ArmScenario) else "pioneer"
    keys = pipeline_keys(robot)
    launch = default_launch(scenario, record=None, max_steps=max_steps)
    t_img: dict[int, float] = {}
    t_cmd: dict[int, float] = {}
    memory: dict[str, list[float]] = {}
    holder: dict = {}

    def watch(sample) -> None:  # callback: only timestamps into dicts (no Zenoh calls, no work)
        now = time.perf_counter()
        key = str(sample.key_expr)
        if key == keys.image:
            holder.setdefault("img", []).append((now, bytes(sample.payload.to_bytes()[:300])))
        elif key == keys.controller_command:
            holder.setdefault("cmd", []).append((now, sample.payload.to_bytes()))

    def during(lx, step: int) -> None:
        if "session" not in holder:
            s = zenoh.open(zenoh_config("client", connect=[loopback(lx.port)]))
            holder["session"] = s
            holder["sub"] = s.declare_subscriber(f"catavs/{robot}/**", watch)
        if during_extra is not None:  # e.g. a live viewer (catavs.view.bench)
            during_extra(lx, step)
        if step % 25 == 0:
            for p in lx.procs:
                rss = _rss_mb(p.popen.pid)
                if rss is not None:
                    memory.setdefault(p.entry.name, []).append(rss)

    t0 = time.perf_counter()
    run = run_launch(launch, robot, during=during)
    wall = time.perf_counter() - t0
    if "session" in holder:
        holder["sub"].undeclare()
        holder["session"].close()
    for t, head in holder.get("img", []):
        n = int.from_bytes(head[:4], "little")
        try:
            stamp = json.loads(head[4:4 + n])["timestamp"]
        except (ValueError, KeyError):
            continue
        step = round((stamp["sec"] + stamp["nsec"] / 1e9) / sc.control.dt_s)
        t_img.setdefault(step, t)  # the teach frames share step 0's timestamp: keep the run's (last)
        t_img[step] = t
    for t, payload in holder.get("cmd", []):
        t_cmd[json.loads(payload)["step"]] = t
    lat = [1e3 * (t_cmd[k] - t_img[k]) for k in t_cmd if k in t_img]
    steps = sorted(t_cmd)
    rate = (len(steps) - 1) / (t_cmd[steps[-1]] - t_cmd[steps[0]]) if len(steps) > 1 else None
    inproc = _in_process(sc, len(steps))
    return {
        "scenario": scenario, "resolution": f"{sc.camera.width_px}x{sc.camera.height_px}",
        "lines": len(sc.lines) + len(sc.line_marks) if robot == "arm" else 1,
        "distributed": {"steps": len(steps), "frame_to_command_ms_p50": _pct(lat, 50),
                        "frame_to_command_ms_p99": _pct(lat, 99), "loop_rate_hz": rate, "wall_s_incl_startup": wall,
                        "converged": bool(run.end.converged) if isinstance(run.end, RunEnd) else None},
        "in_process": inproc,
        "rate_ratio_distributed_over_in_process": rate / inproc["loop_rate_hz"] if rate else None,
        "memory_mb": {name: {"first": v[0], "peak": max(v), "last": v[-1]} for name, v in memory.items()},
    }


def _in_process(sc, steps: int) -> dict:
    """The same stages in one process (arm): render, track, features, control, plant; timed."""
    from catavs.pipeline.arm import ArmController, ArmPlant, arm_task
    from catavs.pipeline.camera import CameraStage
    from catavs.pipeline.estimate import FeatureStage
    from catavs.pipeline.scene import scenario_image_setup
    from catavs.pipeline.streams import model_rng, render_rng
    from catavs.pipeline.tracking import TrackerStage

    task, setup = arm_task(sc), scenario_image_setup(sc)
    ct, ce = cameras(sc)
    plant = ArmPlant(task)
    cam = CameraStage(setup.scene, ct, ce, setup.spec, render_rng(sc.seed), setup.lines_scene)
    tracker = TrackerStage(ce, setup.me_config, setup.n_dots, setup.spec.dot_search_px)
    feats = FeatureStage(ce, setup.me_config, setup.pairs)
    # s* taught as the services do: 5 frames of the desired pose through a tracker of their own
    teach = TrackerStage(ce, setup.me_config, setup.n_dots, setup.spec.dot_search_px)
    taught = []
    for i in range(5):
        frame = cam.render(task.T_c_o_star)
        first = i == 0
        taught.append(feats.estimate(teach.process(
            frame.image, cam.expected_s(task.T_c_o_star) if first and not setup.pairs else None,
            frame.marks_px if first and setup.pairs else None)).s)
    s_star = np.mean(taught, axis=0)
    ctrl = ArmController(task, s_star, plant.T_c_b, model_rng(sc.seed), "image")
    f2c, total = [], []
    for k in range(steps):
        a = time.perf_counter()
        T = plant.T_camera_target()
        frame = cam.render(T)
        b = time.perf_counter()
        first = k == 0
        est = feats.estimate(tracker.process(frame.image, cam.expected_s(T) if first and not setup.pairs else None,
                                             frame.marks_px if first and setup.pairs else None))
        out = ctrl.step(k, est.s, est.valid)
        c = time.perf_counter()
        if out.command is None:
            break
        plant.apply(out.command.twist_vw, sc.control.dt_s)
        d = time.perf_counter()
        f2c.append(1e3 * (c - b))
        total.append(d - a)
    return {"steps": len(total), "frame_to_command_ms_p50": _pct(f2c, 50), "frame_to_command_ms_p99": _pct(f2c, 99),
            "loop_rate_hz": len(total) / sum(total) if total else None,
            "render_ms_mean": None if not total else 1e3 * float(np.mean(total)) - float(np.mean(f2c))}


def bench_record(rates=(50, 100, 200, 400), seconds: float = 3.0, workdir: str | Path = "/tmp") -> dict:
    workdir = Path(workdir)
    out = workdir / f"bench-record-{os.getpid()}.mcap"
    port = free_port()
    rows = []
    with RouterProcess(port):
        wait_for_router(port)
        rec = subprocess.Popen([sys.executable, "-m", "catavs.cli", "service", "recorder", "--port", str(port),
                                "--set", f"out={out}"])
        try:
            with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as session:
                from .service import wait_alive

                wait_alive(session, ["recorder"], threading.Event(), 30.0)
                status = {}
                sub = session.declare_subscriber("catavs/@control/status/recorder", zenoh.handlers.FifoChannel(64))
                img_pub = session.declare_publisher("catavs/bench/camera/image",
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
                small_pub = session.declare_publisher("catavs/bench/controller/status",
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
                rng = np.random.default_rng(0)
                image = rng.integers(0, 255, (480, 640), dtype=np.uint8).tobytes()
                small = RunEnd(timestamp=Timestamp.from_ns(0), steps=1, converged=False, status="x",
                               final_feature_error=0.0)
                sp, se = encode(small)
                published = 0
                for rate in rates:
                    n_img = int(rate * seconds)
                    start = time.perf_counter()
                    sent_small = 0
                    for i in range(n_img):
                        target = start + i / rate
                        while time.perf_counter() < target:
                            time.sleep(min(0.0005, max(0.0, target - time.perf_counter())))
                        msg = RawImage(timestamp=Timestamp.from_ns(time.time_ns()), frame_id="camera", width=640,
                                       height=480, encoding="mono8", step=640, data=image)
                        p, e = encode(msg)
                        img_pub.put(p, encoding=e)
                        while sent_small < (time.perf_counter() - start) * 100:
                            small_pub.put(sp, encoding=se)
                            sent_small += 1
                    elapsed = time.perf_counter() - start
                    published += n_img + sent_small
                    deadline = time.monotonic() + 30
                    written = 0
                    while time.monotonic() < deadline:  # wait for the recorder to report it all
                        s = sub.handler.try_recv()
                        if s is None:
                            time.sleep(0.05)
                            continue
                        status = json.loads(s.payload.to_bytes())
                        written = status["counters"].get("written", 0)
                        if written >= published:
                            break
                    rows.append({"images_per_s_asked": rate, "images_per_s_sent": n_img / elapsed,
                                 "published_total": published, "recorded_total": written,
                                 "lost_total": published - written,
                                 "throughput_mb_s": n_img * 640 * 480 / elapsed / 1e6,
                                 "recorder_rss_mb": _rss_mb(rec.pid),
                                 "recorder_peak_rss_mb": _rss_mb(rec.pid, "VmHWM")})
                sub.undeclare()
        finally:
            rec.send_signal(2)
            rec.wait(60)
        from .replay import replay

        with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as session:
            got, last = [0], [0.0]

            def count(sample) -> None:  # callback: a counter and a clock, nothing else
                got[0] += 1
                last[0] = time.perf_counter()
            sub = session.declare_subscriber("catavs/**", count)
            time.sleep(0.5)  # let the subscription reach the router before replaying
            t0 = time.perf_counter()
            rep = replay(out, port, rate=0)
            deadline = time.monotonic() + 60
            while got[0] < rep.total and time.monotonic() < deadline:
                time.sleep(0.01)
            sub.undeclare()
    size = out.stat().st_size
    out.unlink()
    span = last[0] - t0 - rep.load_s
    return {"rates": rows, "file_mb": size / 1e6,
            "replay": {"messages": rep.total, "received": got[0], "load_s": rep.load_s,
                       "publish_to_last_receipt_s": span,
                       "messages_per_s": got[0] / span if span > 0 else None,
                       "mb_per_s": size / 1e6 / span if span > 0 else None,
                       "recording_span_s": rep.recording_span_s}}
