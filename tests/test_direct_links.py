"""Direct links between the services of a launch (``router.links: direct``, catavs.runtime.config):
peers on tcp/127.0.0.1:<free port>, gossip over their own links only, multicast off; a sample
reaches each subscriber once, peers and clients alike; access-controlled routers keep router links.

Synchronisation is by deadlines on observed state (linked peers, received messages), never sleeps.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest
import zenoh
from test_runtime import IN, OUT, Echo
from test_runtime import features as _features

from catavs.errors import CatavsError
from catavs.runtime import RouterProcess, encode, run_service, zenoh_config
from catavs.runtime.config import LINKS, loopback, service_config
from catavs.runtime.launch import Launch, LaunchFile, default_launch, launch_links

TIMEOUT_S = 20.0


def _json(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


def test_the_direct_config_is_a_loopback_peer_gossiping_over_its_own_links_only():
    c = service_config(7447, "ns1", "direct")
    assert _json(c, "mode") == "peer"
    (listen,) = _json(c, "listen/endpoints")
    assert listen.startswith("tcp/127.0.0.1:") and 1 <= int(listen.rsplit(":", 1)[1]) <= 65535
    assert _json(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _json(c, "scouting/multicast/enabled") is False
    assert _json(c, "scouting/gossip/enabled") is True
    assert _json(c, "scouting/gossip/multihop") is False
    assert _json(c, "scouting/gossip/autoconnect") == {"router": [], "peer": ["router", "peer"]}
    assert _json(c, "namespace") == "ns1"
    r = service_config(7447, None, "router")
    assert _json(r, "mode") == "client" and _json(r, "scouting/gossip/enabled") is False
    assert _json(r, "listen/endpoints") == []
    assert _json(zenoh_config("router", listen=[loopback(7447)]), "scouting/gossip/enabled") is False
    with pytest.raises(CatavsError, match="use router or direct"):
        service_config(7447, None, "mesh")
    assert LINKS == ("router", "direct")


def test_a_router_of_its_own_config_never_gossips():
    with pytest.raises(CatavsError, match="bypass"):
        RouterProcess(config_json5="{}", gossip=True)


def test_launch_links_default_direct_and_router_where_access_is_controlled(tmp_path):
    launch = default_launch("arm-eye-in-hand", record="r.mcap")
    assert launch_links(launch) == "direct"
    assert launch_links(launch, own_router=False) == "router"
    lx = Launch(launch)
    cmds = {p.name: lx.command(p) for p in lx.procs}
    for name in ("camera", "tracker", "features", "controller-arm", "simulator"):
        assert cmds[name][-2:] != ["--links", "router"] and "--links" in cmds[name], name
        assert cmds[name][cmds[name].index("--links") + 1] == "direct"
    assert "--links" not in cmds["recorder"]  # a client of the router: its never_block rule lives there
    composed = Launch(default_launch("arm-eye-in-hand", record=None, compose=True))
    group = composed.procs[0]
    assert group.group == "pipeline" and "--links" in composed.command(group)
    as_router = LaunchFile.model_validate({**launch.model_dump(), "router": {"links": "router"}})
    assert launch_links(as_router) == "router"
    lx = Launch(as_router)
    assert all("--links" not in lx.command(p) for p in lx.procs)
    as_direct = LaunchFile.model_validate({**launch.model_dump(), "router": {"links": "direct"}})
    with pytest.raises(CatavsError, match="bypass its access control"):
        Launch(as_direct, router_json5="{}")
    deployed = Launch(launch, router_json5="{}")  # a deployment's router: router links, no gossip
    assert deployed.links == "router" and all("--links" not in deployed.command(p) for p in deployed.procs)
    with pytest.raises(Exception, match="links"):
        LaunchFile.model_validate({**launch.model_dump(), "router": {"links": "mesh"}})


def test_the_cli_refuses_direct_links_with_a_config_file_in_one_line(tmp_path):
    cfg = tmp_path / "client.json5"
    cfg.write_text("{}")
    for cmd in (["service", "features", "--links", "direct", "--zenoh-config", str(cfg)],
                ["service", "features", "--links", "mesh"],
                ["service-group", "--group", "g", "--member", '{"service": "features"}', "--links", "direct",
                 "--zenoh-config", str(cfg)]):
        proc = subprocess.run([sys.executable, "-m", "catavs.cli", *cmd], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode != 0 and proc.stderr.count("\n") == 1, proc.stderr
        assert "--links" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def _until(predicate, what: str) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {TIMEOUT_S} s: {what}")
        time.sleep(0.01)  # poll interval of a deadline-bounded wait


def test_peers_link_directly_and_every_subscriber_gets_each_sample_once():
    """A peer publisher, an echo service on direct links, a peer and a client subscriber, the
    router gossiping: the peers link to each other, and each sample reaches each subscriber exactly
    once, in order (the client's through the router)."""
    with RouterProcess(gossip=True) as router:
        stop = threading.Event()
        result: dict = {}
        echo = threading.Thread(target=lambda: result.update(run_service(
            Echo(), router.port, stop, config=service_config(router.port, None, "direct"))), daemon=True)
        echo.start()
        got = {"peer": [], "client": []}
        with zenoh.open(service_config(router.port, None, "direct")) as peer, \
                zenoh.open(service_config(router.port, None, "router")) as client:
            subs = [s.declare_subscriber(OUT, lambda sample, w=w: got[w].append(
                    json.loads(sample.payload.to_bytes())["step"])) for s, w in ((peer, "peer"), (client, "client"))]
            pub = peer.declare_publisher(IN, congestion_control=zenoh.CongestionControl.BLOCK)
            _until(lambda: len(list(peer.info.peers_zid())) >= 1, "a direct peer link")  # the echo's session
            with zenoh.open(zenoh_config("client", connect=[router.endpoint])) as probe:
                _until(lambda: any(r.ok is not None for r in probe.liveliness().get("catavs/@live/echo", timeout=1.0)),
                       "the echo's liveliness token")
            _until(lambda: pub.matching_status.matching, "a subscriber to the input")
            n = 200
            for step in range(n):
                payload, encoding = encode(_features(step))
                pub.put(payload, encoding=encoding)
            _until(lambda: len(got["peer"]) >= n and len(got["client"]) >= n, f"{n} echoes at both subscribers")
            payload, encoding = encode(_features(n))  # a last one: any duplicate would have come before it
            pub.put(payload, encoding=encoding)
            _until(lambda: got["peer"][-1:] == [n] and got["client"][-1:] == [n], "the last echo")
            for s in subs:
                s.undeclare()
        stop.set()
        echo.join(TIMEOUT_S)
        assert not echo.is_alive()
    assert got["peer"] == list(range(n + 1)) and got["client"] == list(range(n + 1))
    assert result["received"] == n + 1 and result["published"] == n + 1 and result["dropped"] == 0
