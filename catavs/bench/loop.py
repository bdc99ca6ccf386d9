"""``catavs bench loop`` and ``catavs bench record``: figures for the README (never asserted).

loop: a scenario through the distributed services (lock-step, or real time: the simulator ticks
at ``fps``, the camera renders each view, the tracker takes the newest frame), watched by an
observer client: frame-to-command latency per step (arrival of the step's image at the observer
to arrival of its command: tracker, features and controller plus two hops), the arrival of every
stage's output per step (``stages_plus_hops``: view -> image is render + 2 hops, image -> sites
track + 1 hop, ...), the driver's own frame-to-command latency (capture stamp of the frame to the
command's arrival at the driver, ``frame_to_command_ms`` of the executed commands), the loop's
rate, each service's CPU% and resident memory (first/peak/last) over the run, its CPU time per
step (``cpu_ms_per_step``: CPU % / steps per second, frames per second in real time; less
sensitive than the wall-clock figures to other work on the machine), the tracker's kernel
compile time; then the same stages in one process (render, track, features, control, plant) for
the same number of steps: per-stage p50/p99, per-step cost and rate, and the ratio. Real time adds
``realtime``: the rate asked and sustained (images observed), frames the tracker dropped
(superseded by newer ones), the driver's frame-to-command p50/p99.
``resolution`` (intrinsics scaled) and ``lines`` (the first N) make variants of the scenario.
``hop_trace`` adds ``distributed.hop_trace``: per hop, transit, decode, handle, encode and put
(:mod:`catavs.bench.hops`).
``compose`` runs the same loop with camera, tracker, features and controller in one process group
(:mod:`catavs.runtime.compose`), or (a tuple of names) those only: ``layout`` says which ran
("separate", "composed", "composed:tracker+features+controller"). Composed,
the image, sites and estimate are put on Zenoh only after the command has left (the hand-off goes
first), so the observer cannot time image -> command: ``frame_to_command_ms_p50/p99`` are then
the driver's (the frame's capture stamp to the command's arrival at the simulator, the figure
``driver_frame_to_command_ms_*`` gives in both layouts: compare that one), and
``stages_plus_hops`` only shows the view -> image and command -> executed hops meaningfully;
``memory_mb`` and ``cpu_percent`` name the group ``pipeline``.

record: a recorder process (``catavs service recorder``) fed VGA mono images (binary wire form)
at rising rates, plus a 100 Hz small-message topic: published vs recorded, throughput, the
recorder's peak memory; then the file replayed as fast as possible.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import zenoh

from catavs.bench.stats import percentile as _pct  # the one helper; _pct keeps _in_process as it is
from catavs.bench.stats import summary
from catavs.errors import CatavsError
from catavs.recording import pipeline_keys
from catavs.runner.robots import robot_of
from catavs.runtime.config import free_port, loopback, zenoh_config
from catavs.runtime.launch import default_launch
from catavs.runtime.router import RouterProcess, wait_for_router
from catavs.runtime.run import run_launch
from catavs.runtime.service import HOP_TRACE_ENV
from catavs.runtime.wire import encode
from catavs.scenario import ArmScenario, load_scenario, scenario_to_json
from catavs.schemas import RawImage, RunEnd, Timestamp

__all__ = ["bench_loop", "bench_record"]


def _rss_mb(pid: int, field: str = "VmRSS") -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def bench_loop(scenario: str = "arm-eye-in-hand", max_steps: int | None = None, *, mode: str = "lockstep",
               fps: float | None = None, duration_s: float | None = None, resolution: tuple[int, int] | None = None,
               lines: int | None = None, workdir: str | Path = "/tmp", during_extra=None,
               hop_trace: bool = False, compose: bool | tuple[str, ...] = False,
               observe: str = "all") -> dict:
    """The distributed loop of an arm scenario (lock-step, or real time at ``fps`` for
    ``duration_s``), optionally at another ``resolution`` (W, H: intrinsics scaled) or with its
    first ``lines`` lines; then the same stages in one process. ``hop_trace``: the services record
    their hops (``CATAVS_HOP_TRACE``) and ``distributed.hop_trace`` gives where each hop's time goes
    (:func:`catavs.bench.hops.hop_table`). ``observe="commands"``: the observer subscribes to the
    view and the commands only (composed: the image, sites and estimate then have no subscriber
    outside the group and are not put, counted ``unmatched``; the stage figures are then empty and
    real time's ``fps_sustained`` is the commands' rate). Module doc for the figures."""
    if observe not in ("all", "commands"):
        raise CatavsError(f"--observe {observe!r}: use all or commands")
    if mode not in ("lockstep", "realtime"):
        raise CatavsError(f"--mode {mode!r}: use lockstep or realtime")
    sc = load_scenario(scenario)
    if robot_of(sc) != "arm":
        raise CatavsError(f"{scenario}: bench loop takes an arm scenario")
    sc, variant = _variant(sc, resolution, lines, fps if mode == "realtime" else None)
    if mode == "realtime" and duration_s is not None:
        max_steps = max(2, int(round(duration_s / sc.control.dt_s)))
    path = None
    if variant:
        path = Path(workdir) / f"bench-loop-{os.getpid()}.json"
        path.write_text(scenario_to_json(sc), encoding="utf-8")
    robot = robot_of(sc)
    keys = pipeline_keys(robot)
    sim_params = {"mode": mode, "command_timeout_s": max(0.2, 5 * sc.control.dt_s)} if mode == "realtime" else None
    launch = default_launch(str(path) if path else scenario, record=None, max_steps=max_steps,
                            simulator_params=sim_params, compose=compose)
    watched = {keys.view: "view", keys.image: "image", keys.sites: "sites", keys.estimate: "estimate",
               keys.controller_command: "command", keys.command: "executed"}
    arrivals: list[tuple[float, str, bytes]] = []
    memory: dict[str, list[float]] = {}
    cpu: dict[str, list[tuple[float, float]]] = {}
    holder: dict = {}

    def watch(sample) -> None:  # callback: only timestamps and bytes into a list (no Zenoh calls, no work)
        now = time.perf_counter()
        name = watched.get(str(sample.key_expr))
        if name is not None:
            payload = sample.payload.to_bytes()
            arrivals.append((now, name, bytes(payload[:400]) if name == "image" else payload))

    def during(lx, step: int) -> None:
        if "session" not in holder:
            s = zenoh.open(zenoh_config("client", connect=[loopback(lx.port)]))
            holder["session"] = s
            exprs = [f"catavs/{robot}/**"] if observe == "all" else [keys.view, keys.controller_command, keys.command]
            holder["subs"] = [s.declare_subscriber(e, watch) for e in exprs]
        if during_extra is not None:  # e.g. a live viewer (catavs.bench.view)
            during_extra(lx, step)
        now = time.monotonic()
        if now - holder.get("sampled", 0.0) >= 0.5 or step % 25 == 0:
            holder["sampled"] = now
            for p in lx.procs:
                name, pid = p.name, p.popen.pid
                rss = _rss_mb(pid)
                if rss is not None:
                    memory.setdefault(name, []).append(rss)
                try:
                    t = psutil.Process(pid).cpu_times()
                    cpu.setdefault(name, []).append((now, t.user + t.system))
                except psutil.Error:
                    pass

    trace_dir = tempfile.mkdtemp(prefix="hop-trace-", dir=workdir) if hop_trace else None
    env_before = os.environ.get(HOP_TRACE_ENV)
    if trace_dir is not None:
        os.environ[HOP_TRACE_ENV] = trace_dir  # the launched services inherit it
    t0 = time.perf_counter()
    try:
        run = run_launch(launch, robot, during=during)
    finally:
        if trace_dir is not None:
            if env_before is None:
                os.environ.pop(HOP_TRACE_ENV, None)
            else:
                os.environ[HOP_TRACE_ENV] = env_before
        if path is not None:
            path.unlink(missing_ok=True)
    wall = time.perf_counter() - t0
    if "session" in holder:
        for sub in holder["subs"]:
            sub.undeclare()
        holder["session"].close()
    t = _arrivals_by_step(arrivals, sc.control.dt_s)
    t_img, t_cmd = t["image"], t["command"]
    lat = [1e3 * (t_cmd[k] - t_img[k]) for k in t_cmd if k in t_img]
    driver = [m for m in t["driver_ms"] if m is not None]
    if compose:  # the image is put after the command (module doc): the driver's figure
        lat = driver
    steps = sorted(t_cmd)
    rate = (len(steps) - 1) / (t_cmd[steps[-1]] - t_cmd[steps[0]]) if len(steps) > 1 else None
    hops = {}
    for a, b in (("view", "image"), ("image", "sites"), ("sites", "estimate"), ("estimate", "command"),
                 ("command", "executed")):
        d = [1e3 * (t[b][k] - t[a][k]) for k in t[b] if k in t[a]]
        hops[f"{a}_to_{b}"] = summary(d)
    inproc = _in_process(sc, len(steps))
    out = {
        "scenario": scenario, "mode": mode, "layout": _layout(compose), "observe": observe,
        "unmatched": {name: st.counters.get("unmatched", 0) for name, st in run.statuses.items()
                      if st.counters.get("unmatched")},
        "resolution": f"{sc.camera.width_px}x{sc.camera.height_px}",
        "lines": len(sc.lines) + len(sc.line_marks),
        "distributed": {"steps": len(steps), "frame_to_command_ms_p50": _pct(lat, 50),
                        "frame_to_command_ms_p99": _pct(lat, 99), "loop_rate_hz": rate, "wall_s_incl_startup": wall,
                        "converged": bool(run.end.converged) if isinstance(run.end, RunEnd) else None,
                        "end_status": run.end.status if isinstance(run.end, RunEnd) else None,
                        "driver_frame_to_command_ms_p50": _pct(driver, 50),
                        "driver_frame_to_command_ms_p99": _pct(driver, 99),
                        "stages_plus_hops": hops},
        "in_process": inproc,
        "rate_ratio_distributed_over_in_process": rate / inproc["loop_rate_hz"] if rate and inproc["loop_rate_hz"]
        else None,
        "memory_mb": {name: {"first": v[0], "peak": max(v), "last": v[-1]} for name, v in memory.items()},
        "cpu_percent": {name: 100.0 * (v[-1][1] - v[0][1]) / (v[-1][0] - v[0][0])
                        for name, v in cpu.items() if len(v) > 1 and v[-1][0] > v[0][0]},
        "compile_s": {name: st.figures["kernel_compile_s"] for name, st in run.statuses.items()
                      if "kernel_compile_s" in st.figures},
    }
    per_s = rate if mode == "lockstep" else None  # steps (frames) per second, for CPU ms per step
    if trace_dir is not None:
        from .hops import hop_table

        out["distributed"]["hop_trace"] = hop_table(trace_dir)
        shutil.rmtree(trace_dir, ignore_errors=True)
    if mode == "realtime":
        img_times = sorted(t["image_all"])
        dropped = sum(st.counters.get("superseded", 0) for st in run.statuses.values())
        out["realtime"] = {
            "fps_asked": 1.0 / sc.control.dt_s,
            "fps_sustained": (len(img_times) - 1) / (img_times[-1] - img_times[0]) if len(img_times) > 1 else rate,
            "dropped_frames": dropped, "frame_to_command_ms_p50": _pct(driver, 50) if driver else _pct(lat, 50),
            "frame_to_command_ms_p99": _pct(driver, 99) if driver else _pct(lat, 99),
            "stale_commands": getattr(run.end, "stale_commands", None)}
        per_s = out["realtime"]["fps_sustained"]
    # CPU time per step (frame) of each service: less sensitive to other work on the machine than
    # the wall-clock figures (CPU % over the run / steps per second)
    out["cpu_ms_per_step"] = {name: 10.0 * pct / per_s for name, pct in out["cpu_percent"].items()} if per_s else {}
    return out


def _layout(compose: bool | tuple[str, ...]) -> str:
    """"separate", "composed" (camera+tracker+features+controller in one process) or the group's
    names joined by + ("composed:tracker+features+controller")."""
    if not compose:
        return "separate"
    return "composed" if compose is True else "composed:" + "+".join(compose)


def _variant(sc: ArmScenario, resolution: tuple[int, int] | None, lines: int | None, fps: float | None):
    """The scenario at another resolution (intrinsics scaled), with its first ``lines`` lines, at
    ``fps`` (control period 1 / fps); (scenario, changed)."""
    d = sc.model_dump()
    if resolution is not None:
        w, h = resolution
        if w < 64 or h < 48:
            raise CatavsError(f"--resolution {w}x{h}: too small (at least 64x48)")
        c = d["camera"]
        f = min(w / c["width_px"], h / c["height_px"])
        c.update(width_px=w, height_px=h, gamma_u_px=c["gamma_u_px"] * f, gamma_v_px=c["gamma_v_px"] * f,
                 u0_px=w / 2, v0_px=h / 2)
    if lines is not None:
        if sc.line_marks or not 1 <= lines <= len(sc.lines):
            raise CatavsError(f"--lines {lines}: {sc.name} has {len(sc.lines)} lines (marks: not selectable)")
        d["lines"] = d["lines"][:lines]
    if fps is not None:
        d["control"]["dt_s"] = 1.0 / fps
    if d == sc.model_dump():
        return sc, False
    d["name"] = f"{sc.name}-bench"
    return type(sc).model_validate(d), True


def _arrivals_by_step(arrivals: list, dt: float) -> dict:
    """Arrival times per run step of each watched message; the driver's per-command latencies;
    every image's arrival (the camera's rate)."""
    out: dict = {k: {} for k in ("view", "image", "sites", "estimate", "command", "executed")}
    out["driver_ms"], out["image_all"] = [], []
    for t, name, payload in arrivals:
        try:
            if name == "image":
                n = int.from_bytes(payload[:4], "little")
                stamp = json.loads(payload[4:4 + n])["timestamp"]
                out["image_all"].append(t)
                out["image"][round((stamp["sec"] + stamp["nsec"] / 1e9) / dt)] = t  # teach frames: the run's last
                continue
            msg = json.loads(payload)
        except (ValueError, KeyError):
            continue
        if msg.get("phase", "run") != "run":
            continue
        step = msg["step"]
        if name == "executed":
            out["driver_ms"].append(msg.get("frame_to_command_ms"))
        out[name].setdefault(step, t)
    return out


def _in_process(sc, steps: int) -> dict:
    """The same stages in one process (the one loop, :func:`catavs.runner.robots.simulate`, images):
    render, track, features, control, plant; timed, for at most ``steps`` steps."""
    from catavs.image import render_jit
    from catavs.runner.robots import simulate

    render_jit.warm_up()  # the renderer's kernels loaded before the timed loop, as the camera service does
    timer: dict[str, list[float]] = {}
    simulate(sc, "image", sc.seed, timer=timer, max_steps=steps)
    total = timer.get("step", [])
    n = len(total)
    stage = {name: [1e3 * dt for dt in timer.get(name, [])] for name in ("render", "track", "features", "control")}
    f2c = [stage["track"][k] + stage["features"][k] + stage["control"][k] for k in range(n)]
    return {"steps": n, "frame_to_command_ms_p50": _pct(f2c, 50), "frame_to_command_ms_p99": _pct(f2c, 99),
            "loop_rate_hz": n / sum(total) if total else None,
            "render_ms_mean": None if not total else 1e3 * float(np.mean(total)) - float(np.mean(f2c)),
            "stages_ms": {name: {"p50": _pct(v, 50), "p99": _pct(v, 99)} for name, v in stage.items()}}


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
                from catavs.runtime.service import wait_alive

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
        from catavs.runtime.replay import replay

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
