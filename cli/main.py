"""The ``catavs`` command line. Each command group lives in its own module; all are thin.

A user error (:class:`catavs.errors.CatavsError`) prints one line on stderr and exits with code 2;
a traceback is a bug.

Commands are loaded lazily: ``catavs --help`` imports no command module, ``catavs sim`` imports
only ``cli/sim.py`` (and what it needs). To add a command, write it in a new module under ``cli/``
and add ONE line to :data:`COMMANDS`::

    "camera": ("catavs.cli.camera:app", "Cameras: list, calibrate, ..."),   # a typer.Typer: a group
    "view": ("catavs.cli.view:view", "Show a run's images live."),          # a function: a command

The target is ``module:attribute``; the text is the one-line help ``catavs --help`` shows (the
command's own docstring is its full help). Aliases are lines with the same target.
"""

from __future__ import annotations

import sys

import typer

from catavs.cli.lazy import LazyGroup
from catavs.errors import CatavsError, clean_message

COMMANDS: dict[str, tuple[str, str]] = {
    "scenarios": ("catavs.cli.sim:scenarios", "List the built-in scenarios, one line each."),
    "sim": ("catavs.cli.sim:sim", "Simulate a scenario in one process and print a summary."),
    "demo": ("catavs.cli.launch:demo", "A scenario through the full distributed pipeline, recorded and plotted."),
    "up": ("catavs.cli.launch:up", "Start the services of a launch file (Ctrl-C stops them)."),
    "launch": ("catavs.cli.launch:up", "Alias of up (ROS 2 habit): catavs launch FILE name:=value ..."),
    "dataset": ("catavs.cli.launch:dataset", "Record a dataset through the distributed services."),
    "service": ("catavs.cli.runtime:service", "Run one service (catavs service NAME --help lists its --set keys)."),
    "service-group": ("catavs.cli.group:service_group", "Several services in one process (a process group)."),
    "router": ("catavs.cli.runtime:router", "Run a Zenoh router on 127.0.0.1 until Ctrl-C."),
    "deploy": ("catavs.cli.deploy:deploy", "Start one host of a robot + base-station deployment, or check it."),
    "certs": ("catavs.cli.deploy:certs_app", "Certificates and passwords of a deployment's link."),
    "record": ("catavs.cli.data:record", "Record what is on the router to an MCAP file."),
    "play": ("catavs.cli.data:replay", "Republish a recording with its original timing."),
    "replay": ("catavs.cli.data:replay", "Alias of play."),
    "reprocess": ("catavs.cli.data:reprocess", "Re-run the tracker and features offline on a recording."),
    "topic": ("catavs.cli.topic:app", "Topics on the running router: list, echo, hz (ROS 2 style)."),
    "topics": ("catavs.cli.data:topics", "Topics on the running router: schema, count, rate, size."),
    "echo": ("catavs.cli.data:echo", "Print the messages on a key."),
    "hz": ("catavs.cli.data:hz", "Rate of a key."),
    "status": ("catavs.cli.data:status", "Live services with their counters."),
    "param": ("catavs.cli.param:app", "Parameters of the running services: list, get."),
    "study": ("catavs.cli.study:app", "Studies: convergence, features."),
    "bench": ("catavs.cli.bench:app", "Benchmarks that print figures."),
    "bag": ("catavs.cli.bag:app", "MCAP recordings: info, recover, export (a ROS 2 bag)."),
    "view": ("catavs.cli.view:view", "A Foxglove live view of the running router (ws://127.0.0.1:8765)."),
    "camera": ("catavs.cli.camera:app", "Camera calibration files: import (OpenCV omnidir, Kalibr), calibrate."),
}


def _version(value: bool) -> None:
    if value:
        from catavs import __version__

        typer.echo(f"catavs {__version__}")
        raise typer.Exit(0)


app = typer.Typer(
    name="catavs",
    help="Visual servoing from 3-D lines seen by central catadioptric cameras (Hadj-Abdelkader et al. 2008).",
    cls=LazyGroup,
    rich_markup_mode=None,  # plain help for `catavs --help`: typer's rich help imports markdown-it (~0.1-0.5 s)
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def _root(version: bool = typer.Option(False, "--version", is_eager=True, callback=_version,
                                       help="Print the version and exit.")) -> None:
    """Visual servoing from 3-D lines seen by central catadioptric cameras (Hadj-Abdelkader et al. 2008)."""


LazyGroup.lazy_commands = COMMANDS


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: every user error is one line on stderr and exit code 2."""
    from catavs.cli.warn import one_line_warnings

    one_line_warnings()
    try:
        code = app(args=argv, standalone_mode=False)
    except CatavsError as err:
        typer.echo(f"catavs: error: {clean_message(str(err))}", err=True)
        sys.exit(2)
    except typer.TyperException as err:  # a bad option or argument (click's usage errors)
        if type(err).__name__ == "NoArgsIsHelpError":  # `catavs` or `catavs GROUP` alone: the help
            help_text = err.format_message() if hasattr(err, "format_message") else ""
            if help_text:  # (typer's rich help has already printed itself)
                typer.echo(help_text, err=True)
            sys.exit(2)
        ctx = getattr(err, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        message = err.format_message() if hasattr(err, "format_message") else str(err)
        if message:  # empty for "no arguments: help shown"
            typer.echo(f"catavs: error: {message}{hint}", err=True)
        sys.exit(getattr(err, "exit_code", 2) or 2)
    except (KeyboardInterrupt, typer.Abort):
        typer.echo("catavs: interrupted", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
