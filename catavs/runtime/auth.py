"""Single-host authenticated mode (``catavs up --auth``): the deployment's users and access
control applied to a launch on one host.

By default the loopback router authenticates nobody (docs/security.md). In this mode
:func:`authenticated_launch` writes, in ``<dir>`` (mode 700, files mode 600):

* ``users.txt``: the router's dictionary, one ``user:password`` line per session (each service
  by its name, and the supervisor ``supervisor``), passwords from :func:`secrets.token_urlsafe`;
* ``<session>.json5``: each session's client config (loopback endpoint, its user and password);
* ``router.json5``: the router config, listening on ``tcp/127.0.0.1:<port>`` only, scouting and
  gossip off, ``usrpwd`` authentication, and access control, default deny: a session may put only
  on the keys its service publishes (and its own status and liveliness token) and may subscribe to
  anything. So a session that is not the controller cannot command the driver or end the run, and a
  process without a password cannot connect at all.

It returns the options of :class:`catavs.runtime.launch.Launch` (``router_json5``,
``probe_json5``, ``client_configs``) and the supervisor's client config.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from .config import ROOT, loopback
from .registry import ServiceRegistry

__all__ = ["SUPERVISOR", "authenticated_launch", "session_acl"]

SUPERVISOR = "supervisor"
_LIVELINESS = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query", "reply"]


def _private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)


def _base(mode: str, listen: list[str], connect: list[str]) -> dict:
    return {"mode": mode, "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "listen": {"endpoints": listen}, "connect": {"endpoints": connect}}


def session_acl(publishes: dict[str, list[str]]) -> dict:
    """Access control, default deny: session ``name`` may put only on ``publishes[name]`` (and its
    status and liveliness); every session may subscribe to and receive everything."""
    everything = [f"{ROOT}/**", f"{ROOT}/@live/**", f"{ROOT}/@control/**"]
    rules = [{"id": "receive", "permission": "allow", "flows": ["egress"], "key_exprs": everything,
              "messages": ["put", "delete", "declare_subscriber", *_LIVELINESS]},
             {"id": "subscribe", "permission": "allow", "flows": ["ingress"], "key_exprs": everything,
              "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]}]
    subjects, policies = [], []
    for i, (name, keys) in enumerate(sorted(publishes.items())):
        own = [*keys, f"{ROOT}/@control/status/{name}", f"{ROOT}/@live/{name}"]
        rules.append({"id": f"put-{i}", "permission": "allow", "flows": ["ingress"], "key_exprs": own,
                      "messages": ["put", "delete", "liveliness_token", "reply"]})
        subjects.append({"id": f"s-{i}", "usernames": [name]})
        policies.append({"id": f"p-{i}", "subjects": [f"s-{i}"], "rules": [f"put-{i}", "subscribe", "receive"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def authenticated_launch(launch, port: int, directory: str | Path, services: ServiceRegistry) -> tuple[dict, str]:
    """``(Launch options, supervisor client config JSON)`` of ``launch`` (a LaunchFile) on ``port``
    in authenticated mode; the files are written in ``directory`` (module docstring). ``services``
    (:data:`catavs.services.REGISTRY`) builds each service to ask its topics."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    publishes: dict[str, list[str]] = {SUPERVISOR: []}
    for entry in launch.services:
        if entry.service == "recorder":
            publishes[entry.name] = []
            continue
        svc = services.make_service(entry.service, launch.params_of(entry), entry.name)
        publishes[entry.name] = list(svc.outputs)
    passwords = {name: secrets.token_urlsafe(24) for name in publishes}
    _private(d / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    router = _base("router", [loopback(port)], [])
    router["transport"] = {"auth": {"usrpwd": {"dictionary_file": str((d / "users.txt").resolve())}}}
    router["access_control"] = session_acl(publishes)
    _private(d / "router.json5", json.dumps(router, indent=1))
    files = {}
    for name, password in passwords.items():
        cfg = _base("client", [], [loopback(port)])
        cfg["transport"] = {"auth": {"usrpwd": {"user": name, "password": password}}}
        files[name] = d / f"{name}.json5"
        _private(files[name], json.dumps(cfg, indent=1))
    probe = files.pop(SUPERVISOR).read_text(encoding="utf-8")
    return {"router_json5": json.dumps(router), "probe_json5": probe, "client_configs": files}, probe
