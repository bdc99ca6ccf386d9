"""Zenoh configuration and key names of the catavs runtime.

Every session catavs opens is built by :func:`zenoh_config`: multicast scouting and gossip off, and
explicit TCP endpoints on the loopback address only (``tcp/127.0.0.1:<port>``). Zenoh's defaults are
not safe here: they scout by UDP multicast, listen on every interface and advertise every address.
Addresses of a network namespace a test creates itself (``tcp/10.77.0.<n>:<port>``) are accepted
only with ``allow_netns=True``. Anything else raises :class:`~catavs.errors.CatavsError`.

The user's own robot network (a real robot's router, a base station) is reached only through
addresses the user writes (manifests, launch files, ``--zenoh-config``, driver parameters), with
``allow_remote=True``: then any well-formed ``tcp/``, ``tls/`` or ``quic/`` endpoint is accepted, its
host an IPv4 address, a bracketed IPv6 address (``tcp/[fd00::2]:7447``) or a host name, checked for
form, never against a list (:func:`parse_endpoint`). Wildcard (``0.0.0.0``, ``[::]``), multicast
and broadcast addresses are refused (an explicit interface address, always), and so is metadata
after ``?`` or ``#``. Defaults stay loopback; multicast scouting stays off in every config.

Keys (all valid Zenoh key expressions):

* data: ``catavs/<robot>/<subsystem>/<stream>`` (:func:`topic`), recorded by ``catavs/**``;
* control and status: ``catavs/@control/...`` (:func:`control_key`, :func:`status_key`);
* liveliness: ``catavs/@live/<service>`` (:func:`live_key`).

Chunks that start with ``@`` are not matched by ``**``, so control, status and liveliness traffic
stays out of recordings.

Example::

    port = free_port()
    with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as session: ...
"""

from __future__ import annotations

import ipaddress
import json
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import zenoh

from catavs.errors import CatavsError

__all__ = [
    "ROOT",
    "control_key",
    "free_port",
    "live_key",
    "endpoint_of",
    "loopback",
    "parse_endpoint",
    "status_key",
    "topic",
    "validate_endpoint",
    "zenoh_config",
]

ROOT = "catavs"
Mode = Literal["router", "client", "peer"]

_LOOPBACK = re.compile(r"tcp/127\.0\.0\.1:(\d{1,5})")
_NETNS = re.compile(r"tcp/10\.77\.0\.(\d{1,3}):(\d{1,5})")
_CHUNK = re.compile(r"[A-Za-z0-9_\-.]+")


PROTOCOLS = ("tcp", "tls", "quic")
_HOST_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")
_FORM = "<tcp|tls|quic>/<IPv4, [IPv6] or host name>:<port>"


@dataclass(frozen=True)
class Endpoint:
    """A Zenoh endpoint, parsed: protocol, host (without brackets), port, and what the host is
    (``ipv4``, ``ipv6`` or ``name``)."""

    protocol: str
    host: str
    port: int
    kind: str

    def __str__(self) -> str:
        host = f"[{self.host}]" if self.kind == "ipv6" else self.host
        return f"{self.protocol}/{host}:{self.port}"


def parse_endpoint(endpoint: str) -> Endpoint:
    """``endpoint`` checked for form: ``tcp/``, ``tls/`` or ``quic/``; an IPv4 address, a bracketed
    IPv6 address or a host name (RFC 1123 labels); a port in 1..65535; no wildcard, multicast or
    broadcast address; no ``?``/``#`` metadata. CatavsError (one line) otherwise."""
    def refuse(why: str) -> CatavsError:
        return CatavsError(f"endpoint {endpoint!r} refused: {why} (use {_FORM})")

    if not isinstance(endpoint, str) or not endpoint:
        raise refuse("not a string")
    if any(c in endpoint for c in "?#") or any(c.isspace() for c in endpoint):
        raise refuse("metadata (?/#) and spaces are not accepted")
    protocol, sep, rest = endpoint.partition("/")
    if not sep or protocol not in PROTOCOLS:
        raise refuse(f"protocol {protocol!r} is not one of {', '.join(PROTOCOLS)}")
    if rest.startswith("["):
        host, close, port_text = rest[1:].partition("]")
        if not close or not port_text.startswith(":"):
            raise refuse("an IPv6 address goes in brackets, then :<port>")
        port_text = port_text[1:]
    else:
        host, colon, port_text = rest.rpartition(":")
        if not colon:
            raise refuse("no :<port>")
        if ":" in host:
            raise refuse("an IPv6 address goes in brackets")
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise refuse(f"port {port_text!r} is not in 1..65535")
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        ip = None
    if ip is not None:
        if rest.startswith("[") != (ip.version == 6):
            raise refuse("an IPv6 address goes in brackets, an IPv4 address without")
        if ip.is_unspecified or ip.is_multicast or (ip.version == 4 and ip == ipaddress.IPv4Address("255.255.255.255")):
            raise refuse(f"{host} is a wildcard, multicast or broadcast address: name one interface's address")
        return Endpoint(protocol, str(ip), int(port_text), f"ipv{ip.version}")
    if rest.startswith("["):
        raise refuse(f"{host!r} is not an IPv6 address")
    labels = host.rstrip(".").split(".")
    if len(host) > 253 or not all(_HOST_LABEL.fullmatch(lb) for lb in labels) or labels[-1].isdigit():
        raise refuse(f"{host!r} is neither an IP address nor a host name")
    return Endpoint(protocol, host.lower(), int(port_text), "name")


def endpoint_of(protocol: str, host: str, port: int) -> str:
    """``<protocol>/<host>:<port>``, an IPv6 host in brackets; checked by :func:`parse_endpoint`."""
    h = str(host)
    try:
        if ipaddress.ip_address(h).version == 6:
            h = f"[{h}]"
    except ValueError:
        pass
    return str(parse_endpoint(f"{protocol}/{h}:{port}"))


def validate_endpoint(endpoint: str, allow_netns: bool = False, *, allow_remote: bool = False) -> str:
    """``endpoint`` if it is ``tcp/127.0.0.1:<port>`` (or, with ``allow_netns``,
    ``tcp/10.77.0.<n>:<port>``; with ``allow_remote``, any endpoint :func:`parse_endpoint` accepts:
    the user's own network), with port in 1..65535; CatavsError otherwise."""
    if allow_remote:
        parse_endpoint(endpoint)
        return endpoint
    loop = _LOOPBACK.fullmatch(endpoint) if isinstance(endpoint, str) else None
    netns = _NETNS.fullmatch(endpoint) if isinstance(endpoint, str) and allow_netns else None
    if loop is not None:
        port = int(loop.group(1))
    elif netns is not None and 1 <= int(netns.group(1)) <= 254:
        port = int(netns.group(2))
    else:
        allowed = "tcp/127.0.0.1:<port>" + (" or tcp/10.77.0.<n>:<port>" if allow_netns else "")
        raise CatavsError(f"endpoint {endpoint!r} refused: catavs only uses {allowed}")
    if not 1 <= port <= 65535:
        raise CatavsError(f"endpoint {endpoint!r} refused: port must be in 1..65535")
    return endpoint


def zenoh_config(
    mode: Mode,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    namespace: str | None = None,
    *,
    allow_netns: bool = False,
    allow_remote: bool = False,
) -> zenoh.Config:
    """A Zenoh config: ``mode``, exactly these endpoints, no multicast scouting, no gossip.

    ``namespace`` (Zenoh's session namespace) prefixes every key the session uses, which isolates
    tests and sandboxed replays. A router needs a ``listen`` endpoint, a client a ``connect`` one.
    ``allow_remote`` accepts the user's own addresses (:func:`parse_endpoint`).
    """
    if mode not in ("router", "client", "peer"):
        raise CatavsError(f"unknown Zenoh mode {mode!r}; use router, client or peer")
    listen = [validate_endpoint(e, allow_netns, allow_remote=allow_remote) for e in listen]
    connect = [validate_endpoint(e, allow_netns, allow_remote=allow_remote) for e in connect]
    if mode == "client" and listen:
        raise CatavsError("a client does not listen; give it connect endpoints only")
    if mode == "client" and not connect:
        raise CatavsError("a client needs a connect endpoint, e.g. tcp/127.0.0.1:<port>")
    if mode == "router" and not listen:
        raise CatavsError("a router needs a listen endpoint, e.g. tcp/127.0.0.1:<port>")
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(listen))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    if namespace is not None:
        config.insert_json5("namespace", json.dumps(_check_key(namespace, "namespace")))
    return config


def loopback(port: int) -> str:
    """``tcp/127.0.0.1:<port>``."""
    return validate_endpoint(f"tcp/127.0.0.1:{int(port)}")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free when asked (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _check_key(key: str, what: str) -> str:
    chunks = key.split("/") if isinstance(key, str) else [""]
    if not all(_CHUNK.fullmatch(c) for c in chunks):
        raise CatavsError(f"{what} {key!r} is not a plain key: use letters, digits, _ - . and /")
    return key


def topic(robot: str, subsystem: str, stream: str) -> str:
    """Data key ``catavs/<robot>/<subsystem>/<stream>`` (recorded)."""
    for name, value in (("robot", robot), ("subsystem", subsystem), ("stream", stream)):
        if "/" in value:
            raise CatavsError(f"{name} {value!r} must be a single key chunk (no '/')")
        _check_key(value, name)
    return f"{ROOT}/{robot}/{subsystem}/{stream}"


def control_key(*parts: str) -> str:
    """Control key ``catavs/@control/<parts...>`` (never recorded)."""
    if not parts:
        raise CatavsError("control_key needs at least one part")
    return f"{ROOT}/@control/" + _check_key("/".join(parts), "control key")


def status_key(service: str) -> str:
    """Status key of a service: ``catavs/@control/status/<service>``."""
    return control_key("status", service)


def live_key(service: str) -> str:
    """Liveliness key of a service: ``catavs/@live/<service>``."""
    return f"{ROOT}/@live/" + _check_key(service, "service name")
