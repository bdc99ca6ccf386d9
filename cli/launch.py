"""``catavs up``, ``catavs demo``: launches of the distributed pipeline."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from catavs.cli.output import print_json, print_summary, progress_bar, stdout
from catavs.errors import CatavsError

__all__ = ["dataset", "demo", "up"]


def _event_printer(quiet: bool = False):
    t0 = time.monotonic()

    def on_event(name: str, state: str, detail: str) -> None:
        if not quiet or state in ("exited", "failed", "restarted", "killed"):
            typer.echo(f"[{time.monotonic() - t0:7.2f} s] {name:20s} {state:10s} {detail}", err=True)
    return on_event


def up(
    launch_file: Path = typer.Argument(..., help="Launch file (YAML); built-in ones: catavs/launch/*.yaml."),
    until_end: bool = typer.Option(False, "--until-end", help="Stop when the simulator's run ends."),
    log_dir: Path = typer.Option(None, "--log-dir", help="Write each service's output to DIR/NAME.log."),
    auth: bool = typer.Option(False, "--auth", help="Authenticated mode: a password per session and access "
                              "control on the router (docs/security.md)."),
) -> None:
    """Start the services of a launch file, show their state, stop them all cleanly on Ctrl-C
    (or SIGTERM, SIGHUP: the robot first, the recorder last).

    Example: catavs up catavs/launch/arm-eye-in-hand.yaml --until-end
    """
    import tempfile

    from catavs.runtime.launch import Launch, Shutdown, load_launch, shutdown_signals
    from catavs.runtime.run import run_launch
    from catavs.scenario import ArmScenario, load_scenario

    launch = load_launch(launch_file)
    options, probe, secrets_dir = {}, None, None
    if auth:
        from catavs.runtime.auth import authenticated_launch
        from catavs.runtime.config import free_port

        if launch.namespace:
            raise CatavsError("--auth: the launch may not set a namespace")
        port = launch.router.port or free_port()
        launch = launch.model_copy(update={"router": launch.router.model_copy(update={"port": port})})
        secrets_dir = tempfile.TemporaryDirectory(prefix="catavs-auth-")  # removed at exit
        options, probe = authenticated_launch(launch, port, secrets_dir.name)
    try:
        with shutdown_signals():
            if until_end:
                scenario = launch.params.get("scenario", "arm-eye-in-hand")
                robot = "arm" if isinstance(load_scenario(scenario), ArmScenario) else "pioneer"
                run = run_launch(launch, robot, on_event=_event_printer(), log_dir=log_dir, launch_options=options,
                                 session_json5=probe)
                typer.echo(f"run ended: {run.end.status}" if run.end else "run did not end", err=True)
                raise typer.Exit(0 if run.end is not None and run.end.converged else 1)
            with Launch(launch, _event_printer(), log_dir=log_dir, **options) as lx:
                typer.echo(f"{len(lx.procs)} services on tcp/127.0.0.1:{lx.port}; Ctrl-C stops them", err=True)
                while True:
                    lx.poll()
                    time.sleep(0.1)  # supervision period
    except Shutdown as sig:
        typer.echo(f"stopped on {sig} (robot first, then every service)", err=True)
    finally:
        if secrets_dir is not None:
            secrets_dir.cleanup()


def demo(
    scenario: str = typer.Option("arm-eye-in-hand", "--scenario", help="Scenario to run."),
    report: Path = typer.Option(Path("reports/demo"), "--report", help="Directory for the plots and the recording."),
    camera_format: str = typer.Option("jpeg", "--camera-format", help="jpeg (quality 90), png or raw images "
                                      "on the wire and in the recording (raw: ~250 MB for the eye-in-hand run)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
) -> None:
    """The main job: a scenario (default arm-eye-in-hand) through the full distributed pipeline
    (camera, tracker, features, controller, simulator, recorder: one process each, over Zenoh on
    127.0.0.1), rendered images, recorded; prints the result and writes the report plots.

    Example: catavs demo --scenario pioneer-para --report reports/pioneer
    """
    from catavs.report import write_report
    from catavs.runtime.launch import default_launch
    from catavs.runtime.results import result_from_recording
    from catavs.runtime.run import run_launch
    from catavs.scenario import ArmScenario, load_scenario

    sc = load_scenario(scenario)
    try:
        report.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"--report {report}: cannot create the directory ({err.strerror})") from None
    from catavs.services import parse_params

    parse_params("camera", {"format": camera_format})  # a bad format: one line, before anything starts
    rec = report / "run.mcap"
    launch = default_launch(scenario, record=str(rec), camera_format=camera_format)
    robot = "arm" if isinstance(sc, ArmScenario) else "pioneer"
    budget = sc.control.max_steps if robot == "arm" else None
    with progress_bar(f"demo {sc.name} (distributed)", enabled=not as_json) as bar:
        run = run_launch(launch, robot, on_event=_event_printer(quiet=True), log_dir=report / "logs",
                         progress=(lambda step, err: bar(step + 1, budget or step + 1, err)))
    result = result_from_recording(rec)
    summary = result.summary()
    published, recorded = run.published(), run.recorded()
    lost = {t: published[t] - recorded.get(t, 0) for t in published if published[t] != recorded.get(t, 0)
            and t.startswith("catavs/") and "/@" not in t}
    summary.update({"distributed": True, "services": sorted(run.statuses), "recording": str(rec),
                    "recorded_messages": sum(recorded.values()), "messages_lost_by_recorder": sum(lost.values()),
                    "report": [str(p) for p in write_report(result, report)]})
    if as_json:
        print_json(summary)
    else:
        print_summary(f"catavs demo {sc.name} (distributed)", summary)
        stdout.print(f"report: {report}/  recording: {rec}  logs: {report / 'logs'}/")
    if not summary["converged"] or lost:
        raise typer.Exit(1)


def dataset(
    scenario: str = typer.Argument(..., help="Built-in scenario (or YAML path)."),
    out: Path = typer.Argument(..., help="MCAP file to write, e.g. datasets/arm-eye-in-hand.mcap."),
    jpeg_quality: int = typer.Option(50, "--jpeg-quality", min=1, max=100, help="Quality of the JPEG images."),
    max_steps: int = typer.Option(None, "--max-steps", min=1, help="Stop the run after this many steps."),
) -> None:
    """Record a dataset: the scenario through the distributed services, JPEG images, every topic.

    Example: catavs dataset arm-eye-to-hand datasets/arm-eye-to-hand.mcap --jpeg-quality 50
    """
    from catavs.runtime.launch import default_launch
    from catavs.runtime.run import run_launch
    from catavs.scenario import ArmScenario, load_scenario

    sc = load_scenario(scenario)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"{out}: cannot create the directory ({err.strerror})") from None
    launch = default_launch(scenario, record=str(out), camera_format="jpeg", jpeg_quality=jpeg_quality,
                            max_steps=max_steps)
    robot = "arm" if isinstance(sc, ArmScenario) else "pioneer"
    with progress_bar(f"dataset {sc.name}") as bar:
        run = run_launch(launch, robot, on_event=_event_printer(quiet=True),
                         progress=lambda step, err: bar(step + 1, max_steps or step + 1, err))
    lost = sum(run.published().get(t, 0) - n for t, n in run.recorded().items())
    stdout.print(f"{out}: {out.stat().st_size / 1e6:.2f} MB, {sum(run.recorded().values())} messages, "
                 f"{lost} lost; run: {run.end.status if run.end else 'did not end'}")
