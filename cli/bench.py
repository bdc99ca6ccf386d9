"""``catavs bench``: benchmarks that print figures (never asserted by tests)."""

from __future__ import annotations

import typer

from catavs.cli.output import print_json, print_summary
from catavs.errors import CatavsError

app = typer.Typer(help="Benchmarks (figures for the README).", no_args_is_help=True)


@app.command("control")
def control(
    repeats: int = typer.Option(20000, "--repeats", min=10),
    study_runs: int = typer.Option(2000, "--study-runs", min=1),
    study_steps: int = typer.Option(500, "--study-steps", min=1),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Time per control step with four lines, and batched-study throughput.

    Example: catavs bench control --json
    """
    from catavs.bench.control import bench_control, bench_study

    out = {"control": bench_control(repeats), "study": bench_study(study_runs, study_steps)}
    if as_json:
        print_json(out)
    else:
        print_summary("control step", out["control"])
        print_summary("batched study", out["study"])


@app.command("tracker")
def tracker(
    frames: int = typer.Option(60, "--frames", min=10),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Render / track / estimate cost per frame, growth with lines and resolution, and accuracy.

    Example: catavs bench tracker --json
    """
    from catavs.bench.tracker import bench_tracker

    out = bench_tracker(frames)
    if as_json:
        print_json(out)
        return
    print_summary("640x480, 4 lines", {k: v for k, v in out["vga_4_lines"].items() if not isinstance(v, dict)}
                  | {f"sphere {k}": v for k, v in out["vga_4_lines"]["sphere"].items()}
                  | {f"pixel-conic {k}": v for k, v in out["vga_4_lines"]["pixel_conic"].items()}
                  | {f"sphere numpy {k}": v for k, v in out["vga_4_lines"]["sphere_numpy_reference"].items()})
    for row in out["lines_growth_vga"] + out["resolution_growth_4_lines"] + out["accuracy_90deg_arcs"]:
        print_summary("", row)


@app.command("loop")
def loop(
    scenario: str = typer.Option("arm-eye-in-hand", "--scenario", help="An arm scenario."),
    max_steps: int = typer.Option(None, "--max-steps", min=2, help="Cap the run."),
    mode: str = typer.Option("lockstep", "--mode", help="lockstep (exact) or realtime (the camera's rate)."),
    fps: float = typer.Option(None, "--fps", min=1.0, max=2000.0, help="realtime: frames per second."),
    duration: float = typer.Option(None, "--duration", min=0.1, help="realtime: seconds to run."),
    resolution: str = typer.Option(None, "--resolution", help="WxH, e.g. 640x480 (intrinsics scaled)."),
    lines: int = typer.Option(None, "--lines", min=1, help="Use the scenario's first N lines."),
    as_json: bool = typer.Option(False, "--json"),
    view: bool = typer.Option(False, "--view", help="Loop rate with a Foxglove viewer connected vs without."),
    hop_trace: bool = typer.Option(False, "--hop-trace", help="Where each hop's time goes (transit, decode, "
                                   "handle, encode, put: us p50/p99)."),
    compose: bool = typer.Option(False, "--compose", help="Camera, tracker, features and controller in one "
                                 "process, messages handed over as objects (layout: composed)."),
    process_group: str = typer.Option(None, "--process-group", help="Those services in one process, joined "
                                      "by +, e.g. tracker+features+controller (the camera apart)."),
    observe: str = typer.Option("all", "--observe", help="all, or commands: the bench's observer takes only the "
                                "view and the commands (composed: outputs nobody else takes are not put)."),
) -> None:
    """Frame-to-command latency and loop rate across the services, against the same stages in one
    process; per-stage p50/p99, each service's CPU% and memory over the run.

    Example: catavs bench loop --resolution 640x480 --lines 4 --json [--compose];
    catavs bench loop --mode realtime --fps 100 --duration 10 --resolution 640x480
    """
    from catavs.bench.loop import bench_loop

    res = None
    if resolution is not None:
        w, sep, h = resolution.lower().partition("x")
        if not (sep and w.isdigit() and h.isdigit()):
            raise CatavsError(f"--resolution {resolution!r}: use WxH, e.g. 640x480")
        res = (int(w), int(h))
    if mode == "realtime" and fps is None:
        fps = 25.0
    if view:
        from catavs.bench.view import bench_loop_view

        out = bench_loop_view(scenario, max_steps)
        print_json(out) if as_json else print_summary("loop with a viewer", {
            "without (Hz)": out["without_view"]["loop_rate_hz"], "with (Hz)": out["with_view"]["loop_rate_hz"],
            "ratio": out["rate_ratio_with_view"], "viewer messages": out["viewer"]["messages_received"]})
        return
    if compose and process_group:
        raise CatavsError("--compose and --process-group: give one (--compose is camera+tracker+features+controller)")
    out = bench_loop(scenario, max_steps, mode=mode, fps=fps, duration_s=duration, resolution=res, lines=lines,
                     hop_trace=hop_trace,
                     compose=tuple(process_group.split("+")) if process_group else compose, observe=observe)
    if as_json:
        print_json(out)
    else:
        hops = out["distributed"]["stages_plus_hops"]
        print_summary("distributed", {k: v for k, v in out["distributed"].items()
                                      if k not in ("stages_plus_hops", "hop_trace")})
        print_summary("stage + hops (ms p50/p99)", {k: f"{v['p50_ms']:.2f}/{v['p99_ms']:.2f}" for k, v in hops.items()
                                                    if v["n"]})
        print_summary("in one process", {k: v for k, v in out["in_process"].items() if k != "stages_ms"})
        print_summary("stages in one process (ms p50/p99)",
                      {k: f"{v['p50']:.2f}/{v['p99']:.2f}" for k, v in out["in_process"]["stages_ms"].items()
                       if v["p50"] is not None})
        if "realtime" in out:
            print_summary("real time", out["realtime"])
        print_summary("CPU %", {k: f"{v:.0f}" for k, v in out["cpu_percent"].items()})
        print_summary("CPU ms per step", {k: f"{v:.2f}" for k, v in out["cpu_ms_per_step"].items()})
        trace = out["distributed"].get("hop_trace")
        if trace is not None:
            def us(f):
                return "-" if f["p50_us"] is None else f"{f['p50_us']:.0f}/{f['p99_us']:.0f}"
            print_summary("hops received (us p50/p99: transit decode handle publish)",
                          {k: " ".join(us(v[m]) for m in ("transit", "decode", "handle", "publish"))
                           for k, v in trace["received"].items()})
            print_summary("hops sent (us p50/p99: encode put)",
                          {k: f"{us(v['encode'])} {us(v['put'])}" for k, v in trace["sent"].items()})
        mem = out["memory_mb"]
        print_summary("memory (MB)", {k: f"{v['first']:.0f} -> peak {v['peak']:.0f} -> {v['last']:.0f}"
                                      for k, v in mem.items()})


@app.command("record")
def record(
    seconds: float = typer.Option(3.0, "--seconds", min=0.5, help="Time at each rate."),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Recorder throughput and loss at rising VGA image rates, its memory; replay speed.

    Example: catavs bench record --json
    """
    from catavs.bench.loop import bench_record

    out = bench_record(seconds=seconds)
    if as_json:
        print_json(out)
    else:
        for row in out["rates"]:
            print_summary("", row)
        print_summary("replay", out["replay"])


@app.command("faults")
def faults(
    trials: int = typer.Option(5, "--trials", min=1, help="Short link cuts and command losses to try."),
    long_trials: int = typer.Option(2, "--long-trials", min=0, help="Link cuts longer than the lease."),
    latency_runs: int = typer.Option(2, "--latency-runs", min=1, help="Fault-free runs per link kind (TLS, TCP)."),
    fps: float = typer.Option(60.0, "--fps", min=1.0, help="Frame rate of the fault-free latency runs."),
    latency_only: bool = typer.Option(False, "--latency-only", help="The fault-free latency runs only."),
    hop_trace: bool = typer.Option(False, "--hop-trace", help="Each latency run, stage by stage (CATAVS_HOP_TRACE)."),
    variant: list[str] = typer.Option(None, "--variant", help="A latency run's deployment, key=value[,...] "
                                      "(link=tls|tcp, format=raw|jpeg|png, quality=N, scale=F, compose=yes|no); "
                                      "repeat to compare, alternated. Default: link=tls and link=tcp."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Faults in a two-host deployment (network namespaces; root): stop latency, recovery, messages lost, TLS cost.

    Example: sudo catavs bench faults --json; sudo catavs bench faults --latency-only --hop-trace --latency-runs 1;
    sudo catavs bench faults --latency-only --variant format=jpeg --variant format=raw,compose=yes
    """
    from catavs.bench.faults import bench_faults
    from catavs.cli.output import print_json

    result = bench_faults(trials=trials, long_trials=long_trials, latency_runs=latency_runs, latency_fps=fps,
                          progress=None if as_json else (lambda msg: typer.echo(msg, err=True)),
                          latency_only=latency_only, hop_trace=hop_trace, variants=variant or None)
    if as_json:
        print_json(result)
        return
    _print_link_latency(result["frame_to_command"])
    if latency_only:
        return
    typer.echo(f"{'fault':24s} {'trials':>6s} {'stopped':>7s} {'stop p50/p99 ms':>16s} {'recovery p50/p99 ms':>20s}")
    for row in result["faults"]:
        s, r = row["stop_latency"], row["recovery"]
        def fmt(d):
            return (f"{d['p50_ms']:.0f}/{d['p99_ms']:.0f}" if d["n"] else "-")
        typer.echo(f"{row['fault']:24s} {row['trials']:6d} {row['stopped']:7d} {fmt(s):>16s} {fmt(r):>20s}")
    lost = {t: v["lost"] for t, v in result["messages_lost_across_link"].items() if v["lost"]}
    typer.echo(f"messages lost across the link: {lost or 'none'}")


def _ms(v) -> str:
    """A latency in ms for a table, "-" when none was measured."""
    return "-" if v is None else f"{v:.1f}"


def _print_link_latency(f2c: dict) -> None:
    """The latency runs of ``catavs bench faults``: per run, and stage by stage with --hop-trace."""
    for kind, runs in f2c["runs"].items():
        for i, r in enumerate(runs):
            if "error" in r:
                typer.echo(f"{kind} run {i + 1}: failed: {r['error']}")
                continue
            c = r["capture_to_command"]
            typer.echo(f"{kind} run {i + 1}: {r['fps_sustained'] or 0:.1f} frames/s; view -> command p50 / p99 "
                       f"{_ms(r['frame_to_command_p50_ms'])} / {_ms(r['frame_to_command_p99_ms'])} ms; capture -> "
                       f"command {_ms(c['p50_ms'])} / {_ms(c['p99_ms'])} ms")
            for stage, v in r.get("stages", {}).get("stages", {}).items():
                typer.echo(f"    {stage:20s} p50 {v['p50_us'] / 1e3:8.2f} ms   p99 {v['p99_us'] / 1e3:8.2f} ms")
    each = ", ".join(f"{k} {_ms(f2c['p50_ms'][k])} / {_ms(f2c['p99_ms'][k])} ms" for k in f2c["p50_ms"])
    ratio = f2c["tls_over_tcp_p50"]
    typer.echo(f"frame-to-command at {f2c['fps']:g} frames/s, p50 / p99: {each}"
               + ("" if ratio is None else f", TLS / TCP p50 {ratio:.2f}"))


@app.command("shm")
def shm(
    frames: int = typer.Option(200, "--frames", min=10),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """One VGA image hop (publisher -> router -> subscriber on 127.0.0.1) with and without Zenoh
    shared memory.

    Example: catavs bench shm --json
    """
    from catavs.bench.shm import bench_shm_hop

    out = bench_shm_hop(frames)
    if as_json:
        print_json(out)
    else:
        print_summary("TCP loopback", out["tcp"])
        print_summary("shared memory", out["shm"])
        print_summary("", {"shm_over_tcp_p50": out["shm_over_tcp_p50"]})
