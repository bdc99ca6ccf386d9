"""``catavs param list|get``: the parameters of the services of the running launch.

They are the parameters the launcher (``catavs up``, ``launch``, ``demo``, ``dataset``) started each
service with, defaults filled in, as it wrote them to the run registry (:mod:`catavs.cli.ports`);
only services that hold a liveliness token on the run's router are listed. A service started
alone (``catavs service``) is not in the registry: its parameters are its command line.
"""

from __future__ import annotations

import typer

from catavs.cli.output import print_json, stdout
from catavs.errors import CatavsError

app = typer.Typer(help="Parameters of the running services (the values their launcher started them with): "
                  "list, get.", no_args_is_help=True)


def _params(namespace: str | None) -> tuple[dict, set[str]]:
    from catavs.cli.ports import current_run
    from catavs.runtime.introspect import live_services
    from catavs.runtime.router import wait_for_router

    run = current_run()
    if run is None or "params" not in run:
        raise CatavsError("no running launch in the run registry (start one with catavs up FILE)")
    port = int(run["port"])
    wait_for_router(port, timeout_s=3.0)
    alive = {r["name"] for r in live_services(port, namespace if namespace is not None else run.get("namespace"))}
    return run["params"], alive


@app.command("list")
def list_(namespace: str = typer.Option(None, "--namespace"),
          as_json: bool = typer.Option(False, "--json")) -> None:
    """Every running service's parameters, one `service.key = value` line each.

    Example: catavs param list
    """
    params, alive = _params(namespace)
    rows = {name: p for name, p in params.items() if name in alive}
    if as_json:
        print_json(rows)
        return
    for name, p in rows.items():
        for key, value in p.items():
            stdout.print(f"{name}.{key} = {value!r}", highlight=False, markup=False)
    if not rows:
        stdout.print("no live service of the registered launch")


@app.command("get")
def get(service: str = typer.Argument(..., help="Service name, e.g. camera."),
        key: str = typer.Argument(..., help="Parameter, e.g. format."),
        namespace: str = typer.Option(None, "--namespace")) -> None:
    """One parameter of one running service.

    Example: catavs param get camera format
    """
    import difflib
    import json

    params, alive = _params(namespace)
    if service not in params or service not in alive:
        near = difflib.get_close_matches(service, sorted(alive), n=1)
        raise CatavsError(f"no running service {service!r}{f' (did you mean {near[0]}?)' if near else ''}; "
                          f"running: {', '.join(sorted(alive)) or 'none'}")
    if key not in params[service]:
        near = difflib.get_close_matches(key, list(params[service]), n=1)
        raise CatavsError(f"{service} has no parameter {key!r}{f' (did you mean {near[0]}?)' if near else ''}")
    typer.echo(json.dumps(params[service][key]))
