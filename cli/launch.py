"""``catavs up`` (alias ``launch``), ``catavs demo``, ``catavs dataset``: launches of the distributed pipeline.

Every run shows its phases on stderr (router, services launched, connected, teaching, servoing
with step / error / rate, stopping) and ends with a summary and the paths it wrote. Its router is
in the run registry (:mod:`catavs.cli.ports`): ``catavs topic list`` finds it without ``--port``.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from catavs.cli.output import print_json, print_summary, stdout
from catavs.errors import CatavsError

__all__ = ["apply_launch_args", "dataset", "demo", "up"]


def _event_printer(quiet: bool = False):
    t0 = time.monotonic()

    def on_event(name: str, state: str, detail: str) -> None:
        if not quiet or state in ("exited", "failed", "restarted", "killed"):
            typer.echo(f"[{time.monotonic() - t0:7.2f} s] {name:20s} {state:10s} {detail}", err=True)
    return on_event


def apply_launch_args(launch, args: list[str], where: str):
    """``launch`` with ROS 2 style ``name:=value`` arguments applied: ``scenario:=pioneer-para``
    (a launch parameter), ``camera.format:=jpeg`` (one service's parameter), ``router.port:=7447``.
    Values are YAML scalars or lists. CatavsError (one line) on a malformed or unknown name."""
    import yaml

    from catavs.runtime.launch import LaunchFile, check_launch
    from catavs.services import REGISTRY

    data = launch.model_dump(mode="json")
    by_name = {s["name"]: s for s in data["services"]}
    for arg in args or []:
        name, sep, text = arg.partition(":=")
        if not sep or not name:
            raise CatavsError(f"launch argument {arg!r}: use name:=value (e.g. scenario:=pioneer-para)")
        try:
            value = yaml.safe_load(text) if text else ""
        except yaml.YAMLError:
            raise CatavsError(f"launch argument {arg!r}: the value is not a YAML scalar or list") from None
        head, dot, key = name.partition(".")
        if not dot:
            data["params"][name] = value
        elif head == "router" and key == "port":
            data["router"]["port"] = value
        elif head in by_name:
            by_name[head]["params"][key] = value
        else:
            import difflib

            near = difflib.get_close_matches(head, [*by_name, "router"], n=1)
            hint = f" (did you mean {near[0]}.{key}?)" if near else ""
            raise CatavsError(f"launch argument {arg!r}: no service {head!r} in the launch{hint}")
    try:
        return check_launch(LaunchFile.model_validate(data), where, REGISTRY)
    except Exception as exc:  # pydantic's ValidationError: one line
        from pydantic import ValidationError

        from catavs.errors import first_error

        if isinstance(exc, ValidationError):
            raise CatavsError(f"launch {where}: {first_error(exc, model=LaunchFile)}") from None
        raise


def _with_port(launch):
    """``launch`` on a fixed port (a free one if the file says 0), so that it can be registered."""
    from catavs.runtime.config import free_port
    from catavs.runtime.launch import RouterSpec

    if launch.router.port:
        return launch
    return launch.model_copy(update={"router": RouterSpec(port=free_port())})


def _robot(launch) -> str:
    from catavs.scenario import load_scenario
    from catavs.services.common import robot_of

    return robot_of(load_scenario(launch.params.get("scenario", "arm-eye-in-hand")))


def _recordings(launch) -> list[Path]:
    return [Path(str(s.params["out"])) for s in launch.services if s.service == "recorder" and "out" in s.params]


def launch_params(launch) -> dict:
    """Service name -> the parameters it starts with, defaults filled in (for ``catavs param``)."""
    from catavs.services import parse_params

    return {e.name: parse_params(e.service, launch.params_of(e)).model_dump(mode="json") for e in launch.services}


def _run(launch, label: str, budget: int | None, log_dir: Path | None, enabled: bool = True, during=None,
         **run_options):
    """Run ``launch`` to its end with phases and progress on stderr, registered in the run registry;
    ``during(lx, step)`` (e.g. a live viewer's) is called beside the progress's own."""
    from catavs.cli.ports import Registered
    from catavs.cli.progress import run_progress
    from catavs.runtime.run import run_launch

    robot = _robot(launch)
    with Registered(launch.router.port, label, launch.namespace, launch_params(launch)), \
            run_progress(label, len(launch.services), budget, enabled=enabled) as rp:
        def both(lx, step: int) -> None:
            rp.during(lx, step)
            if during is not None:
                during(lx, step)

        run = run_launch(launch, robot, on_event=rp.event, log_dir=log_dir, progress=rp.step, during=both,
                         console=rp.say, **run_options)
        rp.done(f"services stopped; run {run.end.status if run.end else 'did not end'}"
                f"{f' after {run.end.steps} steps' if run.end else ''}")
    return run, rp


def _console_watch(launch, port: int, config_json5: str | None = None):
    """The loop's load and the robot's watchdog on stderr (:mod:`catavs.runtime.overload`)."""
    from catavs.runtime.overload import console_watch
    from catavs.runtime.run import realtime_launch

    t0 = time.monotonic()
    return console_watch(port, _robot(launch), lambda line: typer.echo(f"[{time.monotonic() - t0:7.2f} s] {line}",
                                                                        err=True),
                         namespace=launch.namespace, config_json5=config_json5, realtime=realtime_launch(launch))


def _lost(run) -> dict[str, int]:
    published, recorded = run.published(), run.recorded()
    return {t: published[t] - recorded.get(t, 0) for t in published if published[t] != recorded.get(t, 0)
            and t.startswith("catavs/") and "/@" not in t}


def up(
    launch_file: Path = typer.Argument(..., help="Launch file (YAML); built-in ones: catavs/launch/*.yaml."),
    args: list[str] = typer.Argument(None, help="name:=value arguments: scenario:=NAME, seed:=N (launch "
                                     "parameters), SERVICE.KEY:=VALUE (one service's), router.port:=N."),
    until_end: bool = typer.Option(False, "--until-end", help="Stop when the simulator's run ends; print "
                                   "the summary and the files written."),
    log_dir: Path = typer.Option(None, "--log-dir", help="Write each service's output to DIR/NAME.log "
                                 "(default: runs/<launch name>-logs)."),
    as_json: bool = typer.Option(False, "--json", help="With --until-end: one JSON object at the end."),
    view: bool = typer.Option(False, "--view", help="Serve a Foxglove live view on ws://127.0.0.1:8765 meanwhile."),
    auth: bool = typer.Option(False, "--auth", help="Authenticated mode: a password per session and access "
                              "control on the router (docs/security.md)."),
    compose: bool = typer.Option(False, "--compose", help="Camera, tracker, features and controller in one "
                                 "process, messages handed over as objects (docs/runtime.md)."),
) -> None:
    """Start the services of a launch file, show their state, stop them all cleanly on Ctrl-C
    (or SIGTERM, SIGHUP: the robot first, the recorder last).

    Its router goes in the run registry: `catavs topic list`, `echo`, `hz`, `status`, `record`
    and `param` find it without --port.

    Example: catavs up catavs/launch/arm-eye-in-hand.yaml --until-end
    """
    import tempfile

    from catavs.cli.view import live_view
    from catavs.runtime.launch import Launch, Shutdown, load_launch, shutdown_signals
    from catavs.scenario import load_scenario
    from catavs.services import REGISTRY

    launch = _with_port(apply_launch_args(load_launch(launch_file, REGISTRY), args, str(launch_file)))
    if compose:
        from catavs.runtime.launch import composed

        launch = composed(launch)
    where = f"tcp/127.0.0.1:{launch.router.port}"
    log_dir = log_dir if log_dir is not None else Path("runs") / f"{launch.name}-logs"
    sc = load_scenario(launch.params.get("scenario", "arm-eye-in-hand")) if view else None
    options, probe, secrets_dir = {}, None, None
    if auth:
        from catavs.runtime.auth import authenticated_launch

        if launch.namespace:
            raise CatavsError("--auth: the launch may not set a namespace")
        secrets_dir = tempfile.TemporaryDirectory(prefix="catavs-auth-")  # removed at exit
        options, probe = authenticated_launch(launch, launch.router.port, secrets_dir.name, REGISTRY)
    try:
        with shutdown_signals():
            if until_end:
                with live_view(view, namespace=launch.namespace, scenario=sc) as viewer:
                    run, rp = _run(launch, launch.name, None, log_dir, enabled=not as_json,
                                   during=viewer.during if viewer is not None else None,
                                   launch_options=options, session_json5=probe)
                summary = {"launch": str(launch_file), "router": where,
                           "status": run.end.status if run.end else None,
                           "converged": bool(run.end is not None and run.end.converged),
                           "steps": run.end.steps if run.end else None, "services": sorted(run.statuses)}
                recs = [p for p in _recordings(launch) if p.is_file()]
                if recs:
                    from catavs.recording.runs import result_from_recording

                    rp.say(f"reading the recording {recs[0]}")
                    summary.update(result_from_recording(recs[0]).summary())
                    summary["recording"] = [f"{p} ({p.stat().st_size / 1e6:.1f} MB)" for p in recs]
                    summary["messages_lost_by_recorder"] = sum(_lost(run).values())
                summary["logs"] = f"{log_dir}/"
                summary["phases_s"] = rp.phases
                if as_json:
                    print_json(summary)
                else:
                    print_summary(f"catavs up {launch_file}", summary)
                raise typer.Exit(0 if summary["converged"] else 1)
            from catavs.cli.ports import Registered

            with Registered(launch.router.port, launch.name, launch.namespace, launch_params(launch)), \
                    Launch(launch, _event_printer(), log_dir=log_dir, **options) as lx, \
                    live_view(view, lx.port, namespace=launch.namespace, scenario=sc), \
                    _console_watch(launch, lx.port, probe):
                typer.echo(f"{len(lx.procs)} services on {where}, logs in {log_dir}/; look with `catavs topic list` "
                           f"or `catavs status` (or --port {lx.port}); Ctrl-C stops them", err=True)
                while True:
                    lx.poll()
                    time.sleep(0.1)  # supervision period
    except Shutdown as sig:
        typer.echo(f"stopped on {sig} (robot first, then every service)", err=True)
    except KeyboardInterrupt:
        typer.echo("stopping", err=True)
    finally:
        if secrets_dir is not None:
            secrets_dir.cleanup()


def _recorder_view(launch):
    """``launch`` with its recorder writing the viewer's topics too (recorder param ``view``)."""
    data = launch.model_dump(mode="json")
    for entry in data["services"]:
        if entry["service"] == "recorder":
            entry["params"] = {**(entry.get("params") or {}), "view": True}
    return type(launch).model_validate(data)


def demo(
    scenario: str = typer.Option("arm-eye-in-hand", "--scenario", help="Scenario to run."),
    report: Path = typer.Option(Path("reports/demo"), "--report", help="Directory for the plots and the recording."),
    camera_format: str = typer.Option("jpeg", "--camera-format", help="jpeg (quality 90), png or raw images "
                                      "on the wire and in the recording (raw: ~250 MB for the eye-in-hand run)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
    driver: str = typer.Option("simulator", "--driver", help="simulator (lock-step) or ros2: in real time, "
                               "through a ROS 2 robot over rmw_zenoh (the simulator playing the robot)."),
    view: bool = typer.Option(False, "--view", help="Serve a Foxglove live view on ws://127.0.0.1:8765 meanwhile."),
) -> None:
    """The main job: a scenario (default arm-eye-in-hand) through the full distributed pipeline
    (camera, tracker, features, controller, simulator, recorder: one process each, over Zenoh on
    127.0.0.1), rendered images, recorded; prints the result and writes the report plots.

    Example: catavs demo --scenario pioneer-para --report reports/pioneer  |  catavs demo --driver ros2
    """
    from catavs.runner.robots import robot_for
    from catavs.runtime.launch import default_launch
    from catavs.scenario import load_scenario
    from catavs.services import parse_params

    sc = load_scenario(scenario)
    try:
        report.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"--report {report}: cannot create the directory ({err.strerror})") from None
    parse_params("camera", {"format": camera_format})  # a bad format: one line, before anything starts
    rec = report / "run.mcap"
    launch = _with_port(default_launch(scenario, record=str(rec), camera_format=camera_format, driver=driver))
    launch = _recorder_view(launch)  # the recording carries the viewer's tf, scene, annotations (docs/viewer.md)
    from catavs.cli.view import live_view

    budget = robot_for(sc).progress_steps(sc)
    with live_view(view, scenario=sc) as viewer:
        run, rp = _run(launch, f"demo {sc.name}", budget, report / "logs", enabled=not as_json,
                       during=viewer.during if viewer is not None else None)
    from catavs.recording.runs import result_from_recording
    from catavs.report import write_report

    rp.say(f"reading the recording {rec} ({rec.stat().st_size / 1e6:.1f} MB)" if rec.is_file() else
           f"no recording at {rec}")
    if driver == "ros2":  # real time: the run's end and the robot's final pose (no per-step plots)
        from catavs.runtime.realtime import realtime_summary

        summary, result = realtime_summary(rec), None
    else:
        result = result_from_recording(rec)
        summary = result.summary()
    lost = _lost(run)
    summary.update({"distributed": True, "services": sorted(run.statuses), "recording": str(rec),
                    "recorded_messages": sum(run.recorded().values()), "messages_lost_by_recorder": sum(lost.values())})
    if result is not None:
        rp.say(f"writing the plots into {report}/")
    summary["report"] = [str(p) for p in write_report(result, report)] if result is not None else []
    rp.say("done")
    summary["phases_s"] = rp.phases | {"total": round(rp.elapsed(), 1)}
    if as_json:
        print_json(summary)
    else:
        print_summary(f"catavs demo {sc.name} (distributed)", summary)
        stdout.print(f"wrote: plots {report}/*.png  recording {rec}  logs {report / 'logs'}/")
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
    from catavs.scenario import load_scenario

    sc = load_scenario(scenario)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CatavsError(f"{out}: cannot create the directory ({err.strerror})") from None
    launch = _with_port(default_launch(scenario, record=str(out), camera_format="jpeg", jpeg_quality=jpeg_quality,
                                       max_steps=max_steps))
    run, _ = _run(launch, f"dataset {sc.name}", max_steps, None)
    lost = sum(run.published().get(t, 0) - n for t, n in run.recorded().items())
    stdout.print(f"wrote {out}: {out.stat().st_size / 1e6:.2f} MB, {sum(run.recorded().values())} messages, "
                 f"{lost} lost; run: {run.end.status if run.end else 'did not end'}")
