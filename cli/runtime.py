"""``catavs service``, ``catavs router``: one service or the router, in this process."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import typer

from catavs.errors import CatavsError

__all__ = ["param_rows", "parse_sets", "router", "service"]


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


def param_rows(kind: str) -> list[dict]:
    """The ``--set`` keys of service ``kind``: name, type, default and meaning of each."""
    from catavs.services import params_model

    rows = []
    for key, f in params_model(kind).model_fields.items():
        bounds = [f"{sym} {getattr(m, attr)}" for m in f.metadata for attr, sym in
                  (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")) if getattr(m, attr, None) is not None]
        rows.append({"key": key, "type": _type_name(f.annotation) + (f" ({', '.join(bounds)})" if bounds else ""),
                     "default": f.get_default(call_default_factory=True), "meaning": f.description or ""})
    return rows


def _type_name(annotation) -> str:
    """``int``, ``raw|jpeg|png`` (a Literal), ``float | None``, ``list[str]``."""
    import typing

    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Literal:
        return "|".join(str(a) for a in args)
    if args:
        if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
            return " | ".join(_type_name(a) for a in args)
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(_type_name(a) for a in args)}]"
    if annotation is type(None):
        return "None"
    return getattr(annotation, "__name__", str(annotation).replace("typing.", ""))


def _print_params(kind: str) -> None:
    from rich.table import Table

    from catavs.cli.output import wide

    table = Table(title=f"catavs service {kind} --set KEY=VALUE", title_justify="left")
    for col in ("key", "type", "default", "meaning"):
        table.add_column(col, overflow="fold", no_wrap=col != "meaning")
    for r in param_rows(kind):
        table.add_row(r["key"], r["type"], "" if r["default"] is None else repr(r["default"]), r["meaning"])
    wide().print(table)


def service(
    ctx: typer.Context,
    name: str = typer.Argument(None, help="camera, tracker, features, controller-arm, controller-pioneer, "
                               "simulator or recorder."),
    port: int = typer.Option(7447, "--port", "-p", help="Router port on 127.0.0.1."),
    namespace: str = typer.Option(None, "--namespace", help="Zenoh namespace (prefixes every key)."),
    instance: str = typer.Option(None, "--name", help="Instance name (liveliness, status; default: NAME)."),
    sets: list[str] = typer.Option(None, "--set", "-s", help="Parameter key=value (repeatable); "
                                   "catavs service NAME --help lists the keys."),
    zenoh_config: Path = typer.Option(None, "--zenoh-config", help="Client config (JSON5) to use instead of "
                                      "tcp/127.0.0.1:PORT: a deployment's, with the service's user and password."),
    show_help: bool = typer.Option(False, "--help", "-h", help="Show this message (with NAME: its --set keys) "
                                   "and exit."),
) -> None:
    """Run one service until Ctrl-C (a client of the router at tcp/127.0.0.1:PORT).

    Example: catavs service camera --port 7447 --set scenario=arm-eye-in-hand --set format=jpeg
    """
    if show_help or name is None:
        typer.echo(ctx.get_help())
        if name is not None:
            _print_params(name)
        elif not show_help:
            raise CatavsError("service: give the service NAME (catavs service NAME --help lists its --set keys)")
        return
    from catavs.runtime.router import wait_for_router
    from catavs.services import parse_params, run_named_service

    params = parse_sets(sets)
    parse_params(name, params)  # bad parameters: one line, before connecting
    config, text = client_config(zenoh_config, namespace)
    log = _service_log(instance or name)
    where = "its --zenoh-config endpoints" if text else f"tcp/127.0.0.1:{port}"
    log.info("starting %s (%.1f s of CPU for start-up); connecting to %s", name, time.process_time(), where)
    wait_for_router(port, timeout_s=10.0, config_json5=text)
    log.info("connected; running (parameters: %s)", ", ".join(f"{k}={v!r}" for k, v in params.items()) or "defaults")
    import zenoh

    from catavs.runtime.logbridge import log_bridge

    with log_bridge(instance or name, port, namespace, None if text is None else zenoh.Config.from_json5(text)):
        counters = run_named_service(name, params, port, namespace, instance, config=config)
    shown = {k: v for k, v in (counters or {}).items() if ":" not in k} if isinstance(counters, dict) else counters
    log.info("stopped; counters: %s", shown)


def client_config(zenoh_config: Path | None, namespace: str | None):
    """``(zenoh.Config, its text)`` of a service's ``--zenoh-config`` file, ``(None, None)`` without
    one (the loopback client config of ``--port``); CatavsError with ``--namespace`` too (the
    namespace belongs in the file)."""
    if zenoh_config is None:
        return None, None
    if namespace:
        raise CatavsError("--namespace and --zenoh-config: give the namespace in the config file")
    import zenoh

    from catavs.deploy.zenoh_configs import read_client_config

    text = read_client_config(zenoh_config)
    return zenoh.Config.from_json5(text), text


def _service_log(name: str):
    """Log lines of a service on stderr with times (a launch writes them to <log dir>/NAME.log)."""
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return logging.getLogger(f"catavs.service.{name}")


service.typer_command_kwargs = {"context_settings": {"help_option_names": []}}  # --help is ours (NAME's keys)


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
    from catavs.cli.ports import Registered

    typer.echo(f"router listening on {'its config endpoints' if text else f'tcp/127.0.0.1:{port}'}", err=True)
    with Registered(port, "router"):
        run_router(port, stop, config_json5=text)
