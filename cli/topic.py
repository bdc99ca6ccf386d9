"""``catavs topic list|echo|hz``: the introspection verbs under ROS 2's names."""

from __future__ import annotations

import typer

from catavs.cli import data

app = typer.Typer(help="Topics on the running router (ROS 2 style): list, echo, hz. Without --port: the "
                  "run `catavs up` or `demo` registered.", no_args_is_help=True)
app.command("list")(data.topics)
app.command("echo")(data.echo)
app.command("hz")(data.hz)
