"""``catavs service``, ``catavs router``: one service or the router, in this process."""

from __future__ import annotations

import threading
from pathlib import Path

import typer

from catavs.errors import CatavsError

__all__ = ["parse_sets", "router", "service"]


def parse_sets(sets: list[str]) -> dict:
    """``["key=value", ...]`` to a dict; values are YAML scalars or lists (``wait_for=[a, b]``)."""
    import yaml

    out = {}
    for item in sets or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CatavsError(f"--set {item!r}: use key=value")
        try:
            out[key.strip()] = yaml.safe_load(value) if value else ""
        except yaml.YAMLError:
            raise CatavsError(f"--set {item!r}: the value is not a YAML scalar or list") from None
    return out


def service(
    name: str = typer.Argument(..., help="camera, tracker, features, controller-arm, controller-pioneer, "
                               "simulator or recorder."),
    port: int = typer.Option(7447, "--port", "-p", help="Router port on 127.0.0.1."),
    namespace: str = typer.Option(None, "--namespace", help="Zenoh namespace (prefixes every key)."),
    instance: str = typer.Option(None, "--name", help="Instance name (liveliness, status; default: NAME)."),
    sets: list[str] = typer.Option(None, "--set", "-s", help="Parameter key=value (repeatable)."),
    zenoh_config: Path = typer.Option(None, "--zenoh-config", help="Client config (JSON5) to use instead of "
                                      "tcp/127.0.0.1:PORT: a deployment's, with the service's user and password."),
) -> None:
    """Run one service until Ctrl-C (a client of the router at tcp/127.0.0.1:PORT)."""
    from catavs.runtime.router import wait_for_router
    from catavs.services import parse_params, run_named_service

    params = parse_sets(sets)
    parse_params(name, params)  # bad parameters: one line, before connecting
    config = text = None
    if zenoh_config is not None and namespace:
        raise CatavsError("--namespace and --zenoh-config: give the namespace in the config file")
    if zenoh_config is not None:
        import zenoh

        from catavs.deploy.zenoh_configs import read_client_config

        text = read_client_config(zenoh_config)
        config = zenoh.Config.from_json5(text)
    wait_for_router(port, timeout_s=10.0, config_json5=text)
    import zenoh

    from catavs.runtime.logbridge import log_bridge

    with log_bridge(instance or name, port, namespace, None if text is None else zenoh.Config.from_json5(text)):
        run_named_service(name, params, port, namespace, instance, config=config)


def router(
    port: int = typer.Option(7447, "--port", "-p", help="Port to listen on, on 127.0.0.1."),
    zenoh_config: Path = typer.Option(None, "--zenoh-config", help="Router config (JSON) instead, e.g. a "
                                      "deployment's: catavs deploy writes it to <run dir>/zenoh/router.json5."),
) -> None:
    """Run a Zenoh router on tcp/127.0.0.1:PORT (multicast scouting off) until Ctrl-C."""
    import signal

    from catavs.runtime.router import run_router

    text = None
    if zenoh_config is not None:
        from catavs.deploy.zenoh_configs import read_client_config

        text = read_client_config(zenoh_config)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    typer.echo(f"router listening on {'its config endpoints' if text else f'tcp/127.0.0.1:{port}'}", err=True)
    run_router(port, stop, config_json5=text)
