"""The Zenoh configs of a deployment: each host's router, and the client config of each session.

Every config has multicast scouting and gossip off and names its endpoints explicitly (validated
by :func:`catavs.runtime.config.validate_endpoint`):

* the robot's router listens on ``tcp/127.0.0.1:<local_port>`` for its services and on
  ``tls/<robot address>:<link.port>`` for the base (mutual TLS: both sides present a certificate
  signed by the deployment's CA);
* the base's router listens on ``tcp/127.0.0.1:<local_port>`` and connects to the robot's TLS
  endpoint (retrying forever: the link may come and go), logging in as ``link-base``;
* every client logs in to its own router with its service name and password.

Access control, default deny, on both routers (:func:`acl`): a local session may put only on
the topics its service publishes (and its own status and liveliness; a process group's session:
its members'), and subscribe to anything;
across the link, subscriptions are declared freely but data is put only on the key expressions in
``link.topics``, plus liveliness and status (checked in network namespaces; notes in the README:
each router must announce the lease, ``enable_mtls`` is needed on both sides, identity across the
link is the peer router's certificate, so per-user rules live on the router the user logs in to).
So a base session that is not the controller cannot put a velocity command, and nothing unlisted
leaves the robot.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from catavs.errors import CatavsError
from catavs.runtime.config import ROOT, endpoint_of, validate_endpoint

from .manifest import DeployManifest, Placement
from .users import LINK_USER, host_users, service_sessions

__all__ = ["NEVER_DROPPED", "acl", "client_config", "crossing_keys", "link_qos_rule", "read_client_config",
           "router_config"]

_LIVE = f"{ROOT}/@live/**"
_STATUS = f"{ROOT}/@control/**"
_PUBSUB = ["put", "delete", "declare_subscriber"]
_LIVELINESS = ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query", "reply"]


def _base(mode: str, listen: list[str], connect: list[str]) -> dict:
    for e in (*listen, *connect):
        validate_endpoint(e, allow_remote=True)  # tcp/, tls/ or quic/; IPv4, [IPv6] or a host name
    return {"mode": mode, "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "listen": {"endpoints": listen}, "connect": {"endpoints": connect}}


def _tls(cert_dir: Path, host: str) -> dict:
    pem, key = str(cert_dir / f"{host}.pem"), str(cert_dir / f"{host}.key")
    return {"root_ca_certificate": str(cert_dir / "ca.pem"), "enable_mtls": True,
            "listen_certificate": pem, "listen_private_key": key,
            "connect_certificate": pem, "connect_private_key": key, "verify_name_on_connect": True}


def router_id(m: DeployManifest, host: str) -> str:
    """The Zenoh id of ``host``'s router: 16 hex digits from the deployment and host names."""
    return hashlib.sha256(f"catavs/{m.name}/{host}".encode()).hexdigest()[:16]


def router_config(m: DeployManifest, host: str, pl: Placement, base_dir: Path, users: dict[str, str]) -> dict:
    """The router config of ``host`` (a dict; ``json.dumps`` it for Zenoh)."""
    spec, robot = m.hosts[host], m.hosts["robot"]
    from .certs import cert_dir as _cert_dir

    cert_dir = _cert_dir(m, base_dir).resolve()
    if m.ros2_robot:
        return rmw_zenohd_config(m) if host == "robot" else _ros2_base_router(m, pl, cert_dir, users)
    link = endpoint_of("tls" if m.link.tls else "tcp", robot.address, m.link.port)
    listen = [f"tcp/127.0.0.1:{spec.local_port}"] + ([link] if host == "robot" else [])
    connect = [link] if host == "base" else []
    cfg = _base("router", listen, connect)
    cfg["id"] = router_id(m, host)
    auth = {"dictionary_file": str(cert_dir / f"{host}-users.txt")}
    if host == "base":
        auth.update(user=LINK_USER, password=users[LINK_USER])  # users: the base's sessions
    cfg["transport"] = {"link": {"tx": {"lease": m.link.lease_ms, "keep_alive": 4}}, "auth": {"usrpwd": auth}}
    if m.link.tls:
        cfg["transport"]["link"]["tls"] = _tls(cert_dir, host)
    if host == "base":
        cfg["connect"].update({"timeout_ms": -1, "exit_on_failure": False,
                               "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}})
    cfg["access_control"] = acl(m, host, pl)
    if m.link.when_full == "drop":
        peer = router_id(m, "base" if host == "robot" else "robot")
        cfg["qos"] = {"network": [link_qos_rule(peer, crossing_keys(m, host, pl) + [_STATUS])]}
    return cfg


#: Key suffixes a router never drops across the link: the run's end (the other host exits on it)
#: and its scenario (what a recording replays); each published once, before or after the run,
#: so blocking on them holds no tick up.
NEVER_DROPPED = ("/sim/end", "/sim/scenario")


def crossing_keys(m: DeployManifest, host: str, pl: Placement) -> list[str]:
    """The keys ``host``'s services publish that ``link.topics`` lets across, but the
    :data:`NEVER_DROPPED` ones (sorted)."""
    import zenoh

    topics = [zenoh.KeyExpr(t) for t in m.link.topics]
    return sorted({k for svc, keys in pl.publishes.items() if pl.host.get(svc) == host for k in keys
                   if any(t.intersects(zenoh.KeyExpr(k)) for t in topics) and not k.endswith(NEVER_DROPPED)})


def link_qos_rule(peer_router_id: str, key_exprs: list[str]) -> dict:
    """A router ``qos.network`` rule: what this router puts on ``key_exprs`` across the link
    (egress to the peer router ``peer_router_id``) is dropped when the link's queue is full, never
    blocking: with BLOCK (the services' publishers), a cut link fills the queue and then the
    router's ingress from every local session whose messages also cross, up to the driver's tick
    (a stop late by that much). A full queue only happens when the link is cut or slower than the
    streams."""
    return {"id": "catavs_link_never_blocks", "zids": [peer_router_id], "messages": ["put", "delete"],
            "flows": ["egress"], "key_exprs": list(key_exprs), "overwrite": {"congestion_control": "drop"}}


def _ros2_base_router(m: DeployManifest, pl: Placement, cert_dir: Path, users: dict[str, str]) -> dict:
    """The base's router when the robot is a ROS 2 robot: its services only, on 127.0.0.1 (the
    driver reaches the robot's rmw_zenohd with its own client session), same users and rules."""
    spec = m.hosts["base"]
    cfg = _base("router", [f"tcp/127.0.0.1:{spec.local_port}"], [])
    cfg["id"] = router_id(m, "base")
    cfg["transport"] = {"auth": {"usrpwd": {"dictionary_file": str(cert_dir / "base-users.txt")}}}
    rules = acl(m, "base", pl)  # without the link's policy: nothing links to this router
    rules["policies"] = [p for p in rules["policies"] if p["id"] != "link-policy"]
    rules["subjects"] = [s for s in rules["subjects"] if s["id"] != "link"]
    used = {r for p in rules["policies"] for r in p["rules"]}
    rules["rules"] = [r for r in rules["rules"] if r["id"] in used]
    cfg["access_control"] = rules
    return cfg


def ros2_driver_id(m: DeployManifest) -> str:
    """The Zenoh id of the base's ROS 2 driver session (the robot's rules name it): 16 hex digits
    from the deployment's name, the first one not 0 (Zenoh refuses leading zeros)."""
    digest = hashlib.sha256(f"catavs/{m.name}/ros2-driver".encode()).hexdigest().lstrip("0")
    return digest[:16]


def rmw_zenohd_config(m: DeployManifest) -> dict:
    """What the ROS 2 robot's rmw_zenohd should run with (``ZENOH_ROUTER_CONFIG_URI``; catavs does
    not start it): listen on the robot's address, scouting off, and access control, default deny:
    the robot's own ROS 2 nodes (on its loopback interface) may do anything; the base's driver
    session (its Zenoh id) may put and subscribe only on ``link.topics`` (``<domain>/...`` data
    keys) and declare and query liveliness tokens under ``@ros2_lv/<domain>/**``."""
    from catavs.runtime.config import endpoint_of

    robot = m.hosts["robot"]
    cfg = _base("router", [endpoint_of("tcp", robot.address, m.link.port), f"tcp/127.0.0.1:{m.link.port}"], [])
    data = [t for t in m.link.topics if not t.startswith("@")]
    live = [t for t in m.link.topics if t.startswith("@ros2_lv/")]
    every = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply"] + _LIVELINESS
    rules = [
        {"id": "local", "permission": "allow", "messages": every, "flows": ["ingress", "egress"], "key_exprs": ["**"]},
        {"id": "local-graph", "permission": "allow", "messages": _LIVELINESS, "flows": ["ingress", "egress"],
         "key_exprs": ["@ros2_lv/**"]},
        {"id": "base-data", "permission": "allow", "messages": _PUBSUB, "flows": ["ingress", "egress"],
         "key_exprs": data},
        {"id": "base-graph", "permission": "allow", "messages": _LIVELINESS, "flows": ["ingress", "egress"],
         "key_exprs": live},
    ]
    subjects = [{"id": "robot-nodes", "interfaces": ["lo"]},
                {"id": "base-driver", "zids": [ros2_driver_id(m)]}]
    policies = [{"id": "robot-nodes-policy", "subjects": ["robot-nodes"], "rules": ["local", "local-graph"]},
                {"id": "base-driver-policy", "subjects": ["base-driver"], "rules": ["base-data", "base-graph"]}]
    cfg["access_control"] = {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
                             "policies": policies}
    return cfg


def client_config(m: DeployManifest, host: str, user: str, password: str) -> dict:
    """The config of a session on ``host`` logging in as ``user``."""
    cfg = _base("client", [], [f"tcp/127.0.0.1:{m.hosts[host].local_port}"])
    cfg["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    return cfg


def acl(m: DeployManifest, host: str, pl: Placement) -> dict:
    """Access-control rules of ``host``'s router (default deny)."""
    rules, subjects, policies = [], [], []

    def rule(rid: str, messages: list[str], keys: list[str], flows: list[str]) -> str:
        rules.append({"id": rid, "permission": "allow", "messages": messages, "flows": flows, "key_exprs": keys})
        return rid

    def policy(sid: str, subject: dict, rule_ids: list[str]) -> None:
        subjects.append({"id": sid, **subject})
        policies.append({"id": f"{sid}-policy", "subjects": [sid], "rules": rule_ids})

    everything = [f"{ROOT}/**", _LIVE, _STATUS]
    receive = rule("receive", _PUBSUB + _LIVELINESS, everything, ["egress"])
    subscribe = rule("subscribe", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                     everything, ["ingress"])
    carried = service_sessions(m, host)  # a process group's session carries its members
    local = [u for u in host_users(m, host) if u != LINK_USER]
    for user in local:
        names = carried.get(user, [user])
        own = [k for n in names for k in pl.publishes.get(n, [])]
        keys = [*own, *(k for n in names for k in (f"{ROOT}/@control/status/{n}", f"{ROOT}/@live/{n}"))]
        put = rule(f"put-{user}", ["put", "delete", "liveliness_token", "reply"], keys, ["ingress"])
        policy(f"local-{user}", {"usernames": [user]}, [put, subscribe, receive])
    topics = list(m.link.topics)
    other = "base" if host == "robot" else "robot"
    # subscriptions may be declared across the link for anything (a rule of exact keys would also refuse
    # wildcard subscriptions such as the recorder's catavs/**); the data itself crosses only for the listed keys
    cross = rule("link", ["put", "delete"], topics + [_STATUS], ["ingress", "egress"])
    declare = rule("link-subscribe", ["declare_subscriber"], everything, ["ingress", "egress"])
    live = rule("link-liveliness", _LIVELINESS, [_LIVE], ["ingress", "egress"])
    link_subject = {"cert_common_names": [other]} if m.link.tls else {"zids": [router_id(m, other)]}
    policy("link", link_subject, [cross, declare, live])
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def read_client_config(path: str | Path) -> str:
    """The JSON text of a (client or router) config file, checked safe: ``mode`` given, multicast
    scouting and gossip off, explicit ``listen`` endpoints (none for a client) and ``connect`` ones,
    each well formed (tcp/, tls/ or quic/; an IPv4 address, a bracketed IPv6 address or a host
    name: the user's own network, :func:`catavs.runtime.config.parse_endpoint`), no plugins, no
    admin space. CatavsError (one line)
    otherwise, or when Zenoh refuses it."""
    import zenoh

    p = Path(path)
    what = f"--zenoh-config {p}"
    if not p.is_file():
        raise CatavsError(f"{what}: not found")
    try:
        cfg = json.loads(p.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError):
        raise CatavsError(f"{what}: not JSON") from None

    def get(obj, *keys):
        for k in keys:
            if not isinstance(obj, dict):
                raise CatavsError(f"{what}: {'/'.join(keys)}: expected an object")
            obj = obj.get(k)
        return obj

    if get(cfg, "mode") not in ("client", "router"):
        raise CatavsError(f"{what}: mode must be client or router")
    scouting = (get(cfg, "scouting", "multicast", "enabled"), get(cfg, "scouting", "gossip", "enabled"))
    if scouting != (False, False):
        raise CatavsError(f"{what}: scouting/multicast/enabled and scouting/gossip/enabled must be false")
    for forbidden in ("plugins", "plugins_loading", "adminspace"):
        if forbidden in cfg:
            raise CatavsError(f"{what}: {forbidden!r} is not allowed (plugins can listen on any interface)")
    for side in ("listen", "connect"):
        endpoints = get(cfg, side, "endpoints")
        if not isinstance(endpoints, list) or not all(isinstance(e, str) for e in endpoints):
            raise CatavsError(f"{what}: {side}/endpoints must be a list of endpoint strings (explicit, even empty)")
        if side == "listen" and cfg["mode"] == "client" and endpoints:
            raise CatavsError(f"{what}: a client does not listen")
        for e in endpoints:
            _base("client", [], [e])
    text = json.dumps(cfg)
    try:
        zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        raise CatavsError(f"{what}: Zenoh refuses it: {str(exc).splitlines()[0][:200]}") from None
    return text
