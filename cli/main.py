"""The ``catavs`` command line. Each command group lives in its own module; all are thin.

A user error (:class:`catavs.errors.CatavsError`) prints one line on stderr and exits with code 2;
a traceback is a bug.
"""

from __future__ import annotations

import sys

import typer

from catavs.cli import bag, bench, data, deploy, launch, runtime, sim, study, view
from catavs.cli import camera as camera_cli
from catavs.errors import CatavsError

app = typer.Typer(
    name="catavs",
    help="Visual servoing from 3-D lines seen by central catadioptric cameras (Hadj-Abdelkader et al. 2008).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.command("scenarios")(sim.scenarios)
app.command("sim")(sim.sim)
app.command("demo")(launch.demo)
app.command("up")(launch.up)
app.command("dataset")(launch.dataset)
app.command("view")(view.view)
app.command("service")(runtime.service)
app.command("router")(runtime.router)
app.command("deploy")(deploy.deploy)
app.add_typer(deploy.certs_app, name="certs")
for _name in ("record", "replay", "reprocess", "topics", "echo", "hz", "status"):
    app.command(_name)(getattr(data, _name))
app.add_typer(study.app, name="study")
app.add_typer(bench.app, name="bench")
app.add_typer(bag.app, name="bag")
app.add_typer(camera_cli.app, name="camera")


def main() -> None:
    """Console-script entry point: every user error is one line on stderr and exit code 2."""
    try:
        code = app(standalone_mode=False)
    except CatavsError as err:
        typer.echo(f"catavs: error: {err}", err=True)
        sys.exit(2)
    except typer.TyperException as err:  # a bad option or argument (click's usage errors)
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
