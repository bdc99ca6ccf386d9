"""User names and passwords of a deployment (Zenoh ``usrpwd`` authentication).

Every session logs in to its host's router: each service as its own name (a process group's
members, one session, as the group's name), each host's deploy
supervisor as ``supervisor-<host>``, and the base's router to the robot's as ``link-base``. The
access-control rules are written for these names. :func:`make_users` (part of ``catavs certs
make``) writes, next to the certificates::

    <host>-sessions.yaml   name: password of every session that runs on <host> (mode 600)
    <host>-users.txt       the router's dictionary: user:password lines of who may log in to it

so each host gets only its own files (the base's sessions include ``link-base``, the login of its
router to the robot's).

Passwords are 32 random URL-safe characters (``secrets.token_urlsafe``).
"""

from __future__ import annotations

import secrets
from pathlib import Path

import yaml

from catavs.errors import CatavsError

__all__ = ["LINK_USER", "check_users", "host_sessions", "host_users", "load_users", "make_users", "service_sessions",
           "session_of", "supervisor_user"]

LINK_USER = "link-base"


def supervisor_user(host: str) -> str:
    return f"supervisor-{host}"


def session_of(entry) -> str:
    """The user a service entry's session logs in as: its process group's name when it has one
    (the group's members share one session), else its own name."""
    return entry.process or entry.name


def service_sessions(m, host: str) -> dict[str, list[str]]:
    """``host``'s service sessions, in manifest order: session name -> the services it carries."""
    out: dict[str, list[str]] = {}
    for s in m.hosts[host].services:
        out.setdefault(session_of(s), []).append(s.name)
    return out


def host_sessions(m, host: str) -> list[str]:
    """Who runs on ``host`` and needs a password: its service sessions, its supervisor, (base) its router."""
    names = [*service_sessions(m, host), supervisor_user(host)]
    return names + ([LINK_USER] if host == "base" else [])


def host_users(m, host: str) -> list[str]:
    """Who logs in to ``host``'s router: its service sessions, its supervisor, and (robot) the base's router."""
    names = [*service_sessions(m, host), supervisor_user(host)]
    return names + ([LINK_USER] if host == "robot" else [])


def make_users(cert_dir: str | Path, m) -> list[Path]:
    d = Path(cert_dir)
    d.mkdir(parents=True, exist_ok=True)
    users = {name: secrets.token_urlsafe(24) for host in m.hosts for name in host_users(m, host)}
    from .certs import write_private

    written = []
    for host in m.hosts:
        sessions = d / f"{host}-sessions.yaml"
        write_private(sessions, yaml.safe_dump({u: users[u] for u in host_sessions(m, host)}, sort_keys=True))
        path = d / f"{host}-users.txt"
        write_private(path, "".join(f"{u}:{users[u]}\n" for u in host_users(m, host)))
        written += [sessions, path]
    return written


def load_users(cert_dir: str | Path, host: str) -> dict[str, str]:
    """The passwords of the sessions of ``host``."""
    path = Path(cert_dir) / f"{host}-sessions.yaml"
    if not path.is_file():
        raise CatavsError(f"{path}: missing (make it with: catavs certs make MANIFEST)")
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise CatavsError(f"{path}: not a mapping of user name to password")
    return data


def check_users(cert_dir: str | Path, m) -> list[str]:
    """Problems with the users of ``m`` in ``cert_dir`` (a missing file, a session without a
    password, a router dictionary out of date)."""
    problems = []
    for host in m.hosts:
        try:
            users = load_users(cert_dir, host)
        except CatavsError as err:
            problems.append(str(err))
            continue
        missing = [u for u in host_sessions(m, host) if u not in users]
        if missing:
            problems.append(f"{Path(cert_dir) / f'{host}-sessions.yaml'}: no password for {', '.join(missing)} "
                            "(the manifest changed: catavs certs make MANIFEST)")
        path = Path(cert_dir) / f"{host}-users.txt"
        for f in (path, Path(cert_dir) / f"{host}-sessions.yaml"):
            if f.is_file() and f.stat().st_mode & 0o077:
                problems.append(f"{f}: readable by others (chmod 600 {f})")
        if not path.is_file():
            problems.append(f"{path}: missing (make it with: catavs certs make MANIFEST)")
        else:
            known = {line.split(":", 1)[0] for line in path.read_text(encoding="utf-8").splitlines() if line}
            absent = [u for u in host_users(m, host) if u not in known]
            if absent:
                problems.append(f"{path}: {', '.join(absent)} cannot log in (catavs certs make MANIFEST)")
    return problems
