"""The deployment's link settings in the routers' configs (no network): what crosses the link is
dropped, never blocking a sender, when the link's queue is full (``link.when_full``, default
"drop"), the rule added next to the recorders' one, scouting still off, endpoints still explicit."""

from __future__ import annotations

import json

import pytest
import zenoh

from catavs.deploy.example import example_manifest, write_manifest
from catavs.deploy.host import plan_host
from catavs.deploy.manifest import load_manifest
from catavs.deploy.zenoh_configs import router_id
from catavs.runtime.recorder import recorder_qos_rule
from catavs.runtime.router import add_qos_network_rule
from catavs.services import REGISTRY


def _routers(tmp_path, **link) -> dict[str, dict]:
    m = example_manifest()
    m["link"].update(link)
    mf, base = load_manifest(write_manifest(tmp_path, m))
    return {h: plan_host(mf, base, h, tmp_path / "run" / h, REGISTRY).router for h in ("robot", "base")}, mf


@pytest.mark.parametrize("tls", [True, False])
def test_each_router_drops_rather_than_blocks_what_crosses_to_the_other(tmp_path, tls):
    routers, mf = _routers(tmp_path, tls=tls)
    for host, other in (("robot", "base"), ("base", "robot")):
        cfg = routers[host]
        (rule,) = cfg["qos"]["network"]
        assert rule["id"] == "catavs_link_never_blocks"
        assert rule["zids"] == [routers[other]["id"]] == [router_id(mf, other)]  # the peer router, nothing else
        assert rule["flows"] == ["egress"] and rule["overwrite"] == {"congestion_control": "drop"}
        assert set(rule["messages"]) == {"put", "delete"}
        keys = set(rule["key_exprs"])
        assert "catavs/@control/**" in keys  # the status every session sends across
        if host == "robot":  # everything the robot's services send across, but the run's end
            assert {"catavs/arm/camera/image", "catavs/arm/camera/frame", "catavs/arm/sim/view",
                    "catavs/arm/sim/state", "catavs/arm/sim/watchdog"} <= keys
            assert "catavs/arm/sim/end" not in keys and "catavs/arm/sim/scenario" not in keys
        else:
            assert {"catavs/arm/controller/command", "catavs/arm/controller/status"} <= keys
            assert not any("/sim/" in k or "/camera/" in k or "/tracker/" in k for k in keys)  # not crossing from here
        # still safe: scouting off, explicit endpoints only
        assert cfg["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
        kind = "tls" if tls else "tcp"
        if host == "robot":
            assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:7450", f"{kind}/10.77.0.1:7447"]
            assert cfg["connect"]["endpoints"] == []
        else:
            assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:7450"]
            assert cfg["connect"]["endpoints"] == [f"{kind}/10.77.0.1:7447"]
        zenoh.Config.from_json5(json.dumps(cfg))  # Zenoh takes it


def test_block_keeps_the_old_behaviour_no_qos_rule(tmp_path):
    routers, _ = _routers(tmp_path, when_full="block")
    assert all("qos" not in cfg for cfg in routers.values())


def test_a_bad_when_full_is_refused(tmp_path):
    m = example_manifest()
    m["link"]["when_full"] = "sometimes"
    with pytest.raises(Exception, match="when_full"):
        load_manifest(write_manifest(tmp_path, m, certs=False))


def test_the_recorders_rule_is_added_to_the_links_not_instead_of_it(tmp_path):
    routers, mf = _routers(tmp_path)
    config = zenoh.Config.from_json5(json.dumps(routers["robot"]))
    add_qos_network_rule(config, recorder_qos_rule(["1234abcd"]))
    rules = json.loads(config.get_json("qos/network"))
    assert [r["id"] for r in rules] == ["catavs_link_never_blocks", "catavs_recorders_never_block"]
    assert rules[0]["zids"] == [router_id(mf, "base")] and rules[1]["zids"] == ["1234abcd"]
    # and on a config without rules (one host's router) it is the only one
    bare = zenoh.Config.from_json5(json.dumps({"mode": "router", "scouting": {"multicast": {"enabled": False}}}))
    add_qos_network_rule(bare, recorder_qos_rule(["1234abcd"]))
    assert [r["id"] for r in json.loads(bare.get_json("qos/network"))] == ["catavs_recorders_never_block"]
