"""``catavs service-group``: several services in one process (a launch's process group).

The launcher starts it for the entries of a launch file that share ``process: <group>``
(:mod:`catavs.runtime.launch`); messages between the members are handed over as objects
(:mod:`catavs.runtime.compose`).
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from catavs.errors import CatavsError
from catavs.runtime.config import _check_key


def _members(specs: list[str]) -> list[dict]:
    """The ``--member`` JSON objects ``{"name", "service", "params"}``; CatavsError (one line) otherwise."""
    out = []
    for i, text in enumerate(specs):
        try:
            m = json.loads(text)
        except ValueError:
            raise CatavsError(f"--member {i + 1}: not JSON ({text[:60]!r})") from None
        if not isinstance(m, dict) or set(m) - {"name", "service", "params"} \
                or not isinstance(m.get("service"), str) or not isinstance(m.get("params", {}), dict) \
                or not isinstance(m.get("name", ""), str):
            raise CatavsError(f"--member {i + 1}: give {{\"name\": \"...\", \"service\": \"...\", "
                              f"\"params\": {{...}}}}")
        name = m.get("name") or m["service"]
        _check_key(name, f"--member {i + 1}: service name")
        if "/" in name:
            raise CatavsError(f"--member {i + 1}: service name {name!r} is not a plain name: no /")
        out.append({"name": name, "service": m["service"], "params": m.get("params", {})})
    return out


def service_group(
    group: str = typer.Option(..., "--group", help="The group's name (its log and its failures name it)."),
    members: list[str] = typer.Option(..., "--member", help='A member: JSON {"name", "service", "params"} '
                                      "(repeatable; at least one)."),
    port: int = typer.Option(7447, "--port", "-p", help="Router port on 127.0.0.1."),
    namespace: str = typer.Option(None, "--namespace", help="Zenoh namespace (prefixes every key)."),
    zenoh_config: Path = typer.Option(None, "--zenoh-config", help="Client config (JSON5) instead of "
                                      "tcp/127.0.0.1:PORT."),
) -> None:
    """Run several services in one process until Ctrl-C, messages between them handed over as objects.

    Example: catavs service-group --group pipeline --port 7447
    --member '{"name": "features", "service": "features", "params": {"scenario": "arm-eye-in-hand"}}'
    --member '{"name": "controller-arm", "service": "controller-arm", "params": {"scenario": "arm-eye-in-hand"}}'
    """
    import logging
    import signal
    import threading

    from catavs.runtime.launch import ALONE_KINDS
    from catavs.runtime.router import wait_for_router
    from catavs.services import make_service, parse_params

    from .runtime import client_config

    specs = _members(members)
    for m in specs:
        if m["service"] in ALONE_KINDS:
            raise CatavsError(f"service-group {group}: a {m['service']} cannot join a process group")
        parse_params(m["service"], m["params"])  # bad parameters: one line, before connecting
    config, text = client_config(zenoh_config, namespace)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    log = logging.getLogger(f"catavs.service-group.{group}")
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, lambda *_: stop.set())
    services = []
    for m in specs:  # built (kernels compiled) before any liveliness token is declared
        service = make_service(m["service"], m["params"], m["name"])
        driver = getattr(service, "driver", None)
        if driver is not None and hasattr(driver, "router_port"):
            driver.router_port = port
        services.append(service)
    from catavs.runtime.compose import check_acyclic, run_group

    check_acyclic(services, group)
    wait_for_router(port, timeout_s=10.0, config_json5=text)
    log.info("running %s in one process", ", ".join(s.name for s in services))
    import zenoh

    from catavs.runtime.logbridge import log_bridge

    with log_bridge(group, port, namespace, None if text is None else zenoh.Config.from_json5(text)):
        results = run_group(group, services, port, stop, namespace, config=config)
    for name, counters in results.items():
        log.info("%s stopped; counters: %s", name, {k: v for k, v in counters.items() if ":" not in k})
