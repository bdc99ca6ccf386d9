"""``catavs bench faults``: faults injected into a two-host deployment in network namespaces.

One deployment of the eye-in-hand arm (robot: camera, driver, a black-box recorder; base: tracker,
features, controller, recorder), real time, mutual TLS. While it runs:

* link cuts shorter than the lease (``ip link set ... down`` for ``short_cut_s``), and longer ones
  (``long_cut_s``: the routers declare the link dead, the controller's liveliness goes, the base
  reconnects);
* command loss: the controller frozen (SIGSTOP) for ``loss_s``, then SIGCONT;
* kill -9 of each service once (the supervisor restarts it).

For each fault: the stop latency (the fault to the driver's Watchdog "stopped", wall clock, the
same machine), the recovery time (the fault's end to Watchdog "running"). Then messages lost per
topic across the link (what the robot's black box recorded against what the base's recorder
recorded, and the reverse), and two fault-free runs per link kind to compare frame-to-command
latency over mutual TLS and over plain TCP (RunEnd's p50/p99, measured by the driver; other
deployments with ``variants``: the link's image format and scale, the base's services composed), at
``latency_fps`` frames/s (default 60, the rate issue 13's two-host targets are set at: the
scenario's control period set to 1 / fps, as ``catavs bench loop --mode realtime --fps`` does).
"""

from __future__ import annotations

import os
import signal
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from catavs.bench.stats import median, summary
from catavs.deploy.example import example_manifest, write_manifest
from catavs.deploy.netns import Deployment, NetnsPair, skip_reason
from catavs.errors import CatavsError
from catavs.scenario import load_scenario, scenario_to_json

__all__ = ["bench_faults"]

KILL_ORDER = [("base", "tracker"), ("robot", "camera"), ("base", "features"), ("base", "controller-arm"),
              ("robot", "simulator"), ("base", "recorder")]


def _messages(path: Path):
    from catavs.recording import read_run

    return list(read_run(path)) if path.is_file() else []


def _counts(paths: list[Path]) -> dict[str, int]:
    out: dict[str, int] = {}
    for p in paths:
        for m in _messages(p):
            out[m.topic] = out.get(m.topic, 0) + 1
    return out


def _pid(dep: Deployment, host: str, name: str) -> int:
    pid = dep.pid(host, name)
    if pid is None:
        raise CatavsError(f"bench faults: no process for {name} on the {host} (logs: {dep.run_dir[host] / 'logs'})")
    return pid


def _ticks(dep: Deployment, seconds: float, dt: float = 0.04) -> None:
    """Let ``seconds`` of driver ticks pass (the driver ticks every dt, faster never)."""
    step = dep.robot_state()["step"]
    dep.wait_step(step + max(1, round(seconds / dt)), timeout_s=120)


#: The latency runs' deployments when no ``--variant`` is given: the example over mutual TLS and
#: over plain TCP (what TLS costs).
DEFAULT_VARIANTS = {"tls": {}, "tcp": {"link": "tcp"}}

#: What a latency run's ``--variant`` may change of the example deployment (``key=value``, comma-separated).
VARIANT_KEYS = {
    "link": "tls or tcp (plain TCP: what TLS costs)",
    "format": "the images across the link: raw (mono8, not re-encoded), jpeg or png (link.images.format)",
    "quality": "JPEG quality 1-100 (link.images.jpeg_quality)",
    "scale": "downsampling of the images across the link, 0 < scale <= 1 (link.images.scale)",
    "compose": "yes: the base's tracker, features and controller in one process group (one session, "
               "messages handed between them); no: each its own process",
}


def parse_variant(spec: str) -> dict:
    """``"format=raw,scale=0.5"`` -> ``{"format": "raw", "scale": 0.5}`` (:data:`VARIANT_KEYS`),
    each value checked as the manifest checks it; CatavsError (one line) otherwise."""
    from pydantic import ValidationError

    from catavs.deploy.manifest import ImageLink

    out: dict = {}
    for item in filter(None, (x.strip() for x in spec.split(","))):
        key, eq, value = item.partition("=")
        if not eq or key not in VARIANT_KEYS:
            raise CatavsError(f"bench faults: --variant {spec!r}: {item!r} is not key=value with a key among "
                              f"{', '.join(VARIANT_KEYS)}")
        if key in out:
            raise CatavsError(f"bench faults: --variant {spec!r}: {key} given twice")
        out[key] = value
    if out.get("link", "tls") not in ("tls", "tcp"):
        raise CatavsError(f"bench faults: --variant {spec!r}: link is tls or tcp, not {out['link']!r}")
    if out.get("compose", "no") not in ("yes", "no"):
        raise CatavsError(f"bench faults: --variant {spec!r}: compose is yes or no, not {out['compose']!r}")
    images = {k2: out[k] for k, k2 in (("format", "format"), ("quality", "jpeg_quality"), ("scale", "scale"))
              if k in out}
    try:
        checked = ImageLink.model_validate(images)
    except ValidationError as err:
        e = err.errors()[0]
        raise CatavsError(f"bench faults: --variant {spec!r}: {e['loc'][0]}: {e['msg']}") from None
    for k, k2 in (("quality", "jpeg_quality"), ("scale", "scale")):
        if k in out:
            out[k] = getattr(checked, k2)
    return out


def bench_faults(trials: int = 5, long_trials: int = 2, short_cut_s: float = 0.6, long_cut_s: float = 2.5,
                 loss_s: float = 0.6, latency_s: float = 8.0, latency_runs: int = 2, latency_fps: float = 60.0,
                 progress: Callable[[str], None] | None = None, latency_only: bool = False,
                 hop_trace: bool = False, variants: list[str] | None = None) -> dict:
    """Run the fault campaign (module docstring); the figures as a dict. The latency runs last
    ``latency_s`` seconds of driver time each, at ``latency_fps`` frames/s. ``latency_only``: the
    latency runs only (no fault). ``hop_trace``: the services of each latency run record their hops
    (``CATAVS_HOP_TRACE``) and each run gives its ``stages`` (:func:`catavs.bench.chain.frame_chain`).
    ``variants``: the latency runs' deployments (:func:`parse_variant` specs, each run ``latency_runs``
    times, alternated: an A/B under the same load), named by their specs; default
    :data:`DEFAULT_VARIANTS`."""
    if not latency_fps > 0 or not latency_s > 0:
        raise CatavsError(f"bench faults: --fps {latency_fps:g} and the latency run's {latency_s:g} s must be > 0")
    chosen = DEFAULT_VARIANTS if not variants else {v: parse_variant(v) for v in variants}
    reason = skip_reason()
    if reason is not None:
        raise CatavsError(f"bench faults needs network namespaces (root, iproute2): {reason}")
    say = progress or (lambda _: None)
    work = Path(tempfile.mkdtemp(prefix="catavs-faults-"))
    pair = NetnsPair(f"cvb{os.getpid() % 100000}")  # per run: two benches at once must not share namespaces
    try:
        if latency_only:
            return {"frame_to_command": _latency_runs(pair, work, say, (latency_s, latency_fps), latency_runs,
                                                      hop_trace, chosen), "work_dir": str(work)}
        return _campaign(pair, work, say, trials, long_trials, short_cut_s, long_cut_s, loss_s,
                         (latency_s, latency_fps), latency_runs, hop_trace, chosen)
    finally:
        pair.close()


def _campaign(pair, work, say, trials, long_trials, short_cut_s, long_cut_s, loss_s, latency, latency_runs,
              hop_trace=False, variants=DEFAULT_VARIANTS):
    faults: list[dict] = []
    dep = Deployment(pair, write_manifest(work / "faults"), work / "faults").start()
    try:
        dep.wait_step(40, watchdog="running", timeout_s=900)  # a deadline only (first start compiles)

        def fault(kind: str, start: Callable[[], None], end: Callable[[], None] | None, hold_s: float) -> None:
            t0 = time.time_ns()
            start()
            t1 = None
            if end is not None:
                _ticks(dep, hold_s)
                t1 = time.time_ns()
                end()
            dep.wait_step(dep.robot_state()["step"] + 10, watchdog="running", timeout_s=120)
            faults.append({"fault": kind, "t0": t0, "t1": t1 or t0})
            say(f"{kind}: done")

        for _ in range(trials):
            fault(f"link cut {short_cut_s:g} s", pair.cut, pair.restore, short_cut_s)
        for _ in range(long_trials):
            fault(f"link cut {long_cut_s:g} s", pair.cut, pair.restore, long_cut_s)
        for _ in range(trials):
            pid = _pid(dep, "base", "controller-arm")
            fault(f"command loss {loss_s:g} s", lambda p=pid: os.kill(p, signal.SIGSTOP),
                  lambda p=pid: os.kill(p, signal.SIGCONT), loss_s)
        for host, name in KILL_ORDER:
            pid = _pid(dep, host, name)
            fault(f"kill -9 {name}", lambda p=pid: os.kill(p, signal.SIGKILL), None, 0.0)
        codes = dep.wait(timeout_s=600)
    finally:
        pair.restore()
        dep.stop()
    robot_mcap = work / "faults" / "robot" / "robot.mcap"
    events = [m.data for m in _messages(robot_mcap) if m.topic.endswith("/sim/watchdog")]
    table: dict[str, dict] = {}
    for f in faults:
        stop = next((e for e in events if e["state"] == "stopped" and e["wall_time_ns"] >= f["t0"]), None)
        run = next((e for e in events if e["state"] == "running" and e["wall_time_ns"] >= f["t1"]), None)
        row = table.setdefault(f["fault"], {"stop": [], "recovery": [], "reasons": set()})
        if stop is not None and (run is None or stop["wall_time_ns"] <= run["wall_time_ns"]):
            row["stop"].append((stop["wall_time_ns"] - f["t0"]) / 1e6)
            row["reasons"].add(stop["reason"].split(" (")[0].split(" for ")[0])
        row["recovery"].append(None if run is None else (run["wall_time_ns"] - f["t1"]) / 1e6)
    base_dir = work / "faults" / "base"
    robot_counts = _counts([robot_mcap])
    base_counts = _counts(sorted(base_dir.glob("base*.mcap")))
    lost = {}
    for topic in sorted(set(robot_counts) | set(base_counts)):
        a, b = robot_counts.get(topic, 0), base_counts.get(topic, 0)
        if "/controller/" in topic:  # published on the base
            lost[topic] = {"base": b, "robot": a, "lost": b - a}
        elif "/sim/" in topic or "/camera/" in topic:  # published on the robot
            lost[topic] = {"robot": a, "base": b, "lost": a - b}
    ends = [m.data for m in _messages(robot_mcap) if m.topic.endswith("/sim/end")]
    return {
        "deployment_exit_codes": codes, "run_converged": bool(ends and ends[-1]["converged"]),
        "run_steps": ends[-1]["steps"] if ends else None,
        "stale_commands_ignored": ends[-1].get("stale_commands") if ends else None,
        "faults": [{"fault": k, "trials": len(v["recovery"]), "stopped": len(v["stop"]),
                    "stop_latency": summary(v["stop"], maximum=True),
                    "recovery": summary(v["recovery"], maximum=True),
                    "stopped_by": sorted(v["reasons"])} for k, v in table.items()],
        "messages_lost_across_link": lost,
        "frame_to_command": _latency_runs(pair, work, say, latency, latency_runs, hop_trace, variants),
        "work_dir": str(work),
    }


def _latency_runs(pair: NetnsPair, work: Path, say, latency: tuple[float, float], latency_runs: int,
                  hop_trace: bool, variants: dict[str, dict] = DEFAULT_VARIANTS) -> dict:
    """``latency_runs`` fault-free runs per variant (default TLS and TCP), the variants alternated
    (A/B under the same load): per variant its runs and the medians over them of p50 / p99."""
    latency_s, fps = latency
    runs: dict[str, list] = {name: [] for name in variants}
    for i in range(latency_runs):
        for j, (name, variant) in enumerate(variants.items()):
            say(f"latency run {i + 1}/{latency_runs} of {name} at {fps:g} frames/s")
            try:
                runs[name].append(_latency_run(pair, work / f"lat-{j}-{i}", variant, latency_s, fps, hop_trace))
            except CatavsError as err:  # one failed run is reported, not the whole campaign lost
                say(str(err))
                runs[name].append({"error": str(err)})
    ok = {k: [r for r in v if "error" not in r] for k, v in runs.items()}
    p50 = {k: median(r["frame_to_command_p50_ms"] for r in v) for k, v in ok.items()}
    p99 = {k: median(r["frame_to_command_p99_ms"] for r in v) for k, v in ok.items()}
    ratio = p50["tls"] / p50["tcp"] if p50.get("tls") is not None and p50.get("tcp") else None
    c50 = {k: median(r["capture_to_command"]["p50_ms"] for r in v) for k, v in ok.items()}
    c99 = {k: median(r["capture_to_command"]["p99_ms"] for r in v) for k, v in ok.items()}
    return {"fps": fps, "variants": variants, "runs": runs, "p50_ms": p50, "p99_ms": p99, "tls_over_tcp_p50": ratio,
            "capture_to_command_p50_ms": c50, "capture_to_command_p99_ms": c99}


#: The base's services a ``compose=yes`` variant puts in one process group, and the group's name.
COMPOSED = ("tracker", "features", "controller-")
COMPOSED_GROUP = "pipeline"


def latency_manifest(d: Path, variant: dict, seconds: float, fps: float) -> dict:
    """The example deployment for one fault-free latency run: the scenario's control period
    1 / ``fps`` (a variant written to ``d``/scenario.json), ``seconds`` of driver steps, with the
    ``variant``'s changes (:func:`parse_variant`)."""
    m = example_manifest()
    m["link"]["tls"] = variant.get("link", "tls") == "tls"
    images = m["link"]["images"]
    for k, k2 in (("format", "format"), ("quality", "jpeg_quality"), ("scale", "scale")):
        if k in variant:
            images[k2] = variant[k]
    if "compose" in variant:
        for e in m["hosts"]["base"]["services"]:
            e.pop("process", None)
            if variant["compose"] == "yes" and e["service"].startswith(COMPOSED):
                e["process"] = COMPOSED_GROUP
    sc = load_scenario(m["params"]["scenario"])
    sc = type(sc).model_validate({**sc.model_dump(), "name": f"{sc.name}-{fps:g}fps",
                                  "control": {**sc.control.model_dump(), "dt_s": 1.0 / fps}})
    d.mkdir(parents=True, exist_ok=True)
    path = d / "scenario.json"
    path.write_text(scenario_to_json(sc), encoding="utf-8")
    m["params"]["scenario"] = str(path)
    sim = next(s for s in m["hosts"]["robot"]["services"] if s["service"] == "simulator")
    sim["params"] = {"max_steps": max(2, round(seconds * fps))}
    return m


def capture_to_command(messages) -> dict:
    """The frame's capture to its command reaching the robot, from the robot's black box: each
    recorded command's ``capture_ns`` (the camera's wall clock, after the render) against its
    ``log_time`` (the recorder's receive time, wall-aligned): ms, p50 / p99 / max. Unlike the
    driver's figure (which starts when the View leaves the driver), this one leaves out the
    simulated camera's trigger and render, what a real camera does not add."""
    ms = [(m.log_time_ns - m.data["capture_ns"]) / 1e6 for m in messages
          if m.topic.endswith("/controller/command") and m.data.get("capture_ns") is not None]
    return summary(ms, maximum=True)


def _latency_run(pair: NetnsPair, d: Path, variant: dict, seconds: float, fps: float,
                 hop_trace: bool = False) -> dict:
    """One fault-free run of ``seconds`` of driver time at ``fps`` frames/s of the deployment
    ``variant`` (:func:`latency_manifest`); the driver's figures (with ``hop_trace``, also its
    ``stages``: :func:`catavs.bench.chain.frame_chain`)."""
    from catavs.runtime.service import HOP_TRACE_ENV

    m = latency_manifest(d, variant, seconds, fps)
    tls = m["link"]["tls"]
    trace_dir = d / "hop-trace"
    env_before = os.environ.get(HOP_TRACE_ENV)
    if hop_trace:
        trace_dir.mkdir(parents=True, exist_ok=True)
        os.environ[HOP_TRACE_ENV] = str(trace_dir)  # both hosts' services inherit it
    try:
        dep = Deployment(pair, write_manifest(d, m), d, [] if tls else ["--allow-plain"]).start()
    finally:
        if env_before is None:
            os.environ.pop(HOP_TRACE_ENV, None)
        else:
            os.environ[HOP_TRACE_ENV] = env_before
    try:
        dep.wait(timeout_s=300)
    finally:
        dep.stop()
    robot = _messages(d / "robot" / "robot.mcap")
    ends = [x.data for x in robot if x.topic.endswith("/sim/end")]
    if not ends:  # the black box (never blocking: it drops when behind) missed it; the base's recorder has it
        ends = [x.data for p in sorted((d / "base").glob("base*.mcap")) for x in _messages(p)
                if x.topic.endswith("/sim/end")]
    if len(ends) != 1:
        tail = " | ".join(dep.output("robot").strip().splitlines()[-3:])
        raise CatavsError(f"bench faults: the {'TLS' if tls else 'TCP'} latency run in {d} did not end ({tail})")
    end = ends[0]
    if end.get("frame_to_command_p50_ms") is None:
        raise CatavsError(f"bench faults: the {'TLS' if tls else 'TCP'} latency run in {d} commanded no frame")
    out = {k: end[k] for k in ("frame_to_command_p50_ms", "frame_to_command_p99_ms", "commanded_frames")}
    out["steps"], out["run_time_s"] = end.get("steps"), end.get("run_time_s")
    out["fps_sustained"] = (end["steps"] / end["run_time_s"]) if end.get("run_time_s") else None
    out["capture_to_command"] = capture_to_command(robot)
    if hop_trace:
        from catavs.bench.chain import frame_chain

        out["stages"] = frame_chain(trace_dir)
    return out
