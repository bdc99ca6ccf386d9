"""Real addresses: manifests, launch files (driver parameters) and --zenoh-config accept the
user's own network (IPv4, IPv6, host names; tcp, tls, quic), checked for form, not against a list;
garbage is one clear line. Nothing here connects anywhere: configs are built, never opened."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from catavs.deploy.certs import check_certs, make_certs
from catavs.deploy.example import example_manifest
from catavs.deploy.host import plan_host
from catavs.deploy.manifest import load_manifest
from catavs.errors import CatavsError
from catavs.runtime.config import endpoint_of, parse_endpoint, validate_endpoint, zenoh_config
from catavs.services import REGISTRY

GOOD = ["tcp/192.168.1.10:7447", "tls/10.0.0.2:7447", "quic/172.16.4.1:7447", "tcp/[fd00::2]:7447",
        "tls/[2001:db8::1]:443", "tcp/ur10e-01:7447", "tls/robot.lab.example.org:7447", "quic/Pioneer.local:1"]
BAD = {
    "tcp/192.168.1.10": "no :<port>",
    "tcp/192.168.1.10:0": "not in 1..65535",
    "tcp/192.168.1.10:65536": "not in 1..65535",
    "udp/192.168.1.10:7447": "protocol 'udp'",
    "ws/robot:80": "protocol 'ws'",
    "192.168.1.10:7447": "protocol",
    "tcp/0.0.0.0:7447": "wildcard",
    "tcp/[::]:7447": "wildcard",
    "tcp/224.0.0.224:7446": "multicast",
    "tcp/[ff02::1]:7447": "multicast",
    "tcp/255.255.255.255:7447": "broadcast",
    "tcp/fd00::2:7447": "brackets",
    "tcp/[10.0.0.1]:7447": "brackets",
    "tcp/[robot]:7447": "not an IPv6 address",
    "tcp/999.1.1.1:7447": "neither an IP address nor a host name",
    "tcp/-robot:7447": "neither an IP address nor a host name",
    "tcp/ro bot:7447": "spaces",
    "tcp/robot:7447#iface=eth0": "metadata",
    "tcp/robot:7447?rel=0": "metadata",
    "": "not a string",
}


@pytest.mark.parametrize("endpoint", GOOD)
def test_the_users_own_addresses_are_accepted_for_form(endpoint):
    assert str(parse_endpoint(endpoint)) == endpoint.replace("Pioneer", "pioneer")
    cfg = zenoh_config("client", connect=[endpoint], allow_remote=True)  # built, never opened
    assert json.loads(cfg.get_json("connect/endpoints")) == [endpoint]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    with pytest.raises(CatavsError, match="refused"):  # still refused where only loopback is meant
        validate_endpoint(endpoint)


@pytest.mark.parametrize(("endpoint", "why"), sorted(BAD.items()))
def test_garbage_is_refused_in_one_line(endpoint, why):
    with pytest.raises(CatavsError, match="refused") as exc:
        validate_endpoint(endpoint, allow_remote=True)
    assert why in str(exc.value) and "\n" not in str(exc.value)


def test_ipv6_hosts_are_bracketed():
    assert endpoint_of("tls", "fd00::2", 7447) == "tls/[fd00::2]:7447"
    assert endpoint_of("tcp", "robot.lab", 7447) == "tcp/robot.lab:7447"


def _manifest(tmp_path, robot: str, base: str):
    m = example_manifest(blackbox=False)
    m["hosts"]["robot"]["address"], m["hosts"]["base"]["address"] = robot, base
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(m), encoding="utf-8")
    return path


@pytest.mark.parametrize(("robot", "base", "link"), [
    ("192.168.1.10", "192.168.1.20", "tls/192.168.1.10:7447"),
    ("fd00::10", "fd00::20", "tls/[fd00::10]:7447"),
    ("ur10e.lab.example", "base-station.lab.example", "tls/ur10e.lab.example:7447"),
])
def test_manifests_take_real_addresses_and_certificates_name_them(tmp_path, robot, base, link):
    from catavs.deploy.users import make_users

    mf, d = load_manifest(_manifest(tmp_path, robot, base))
    hosts = {h: s.address for h, s in mf.hosts.items()}
    make_certs(d / mf.link.certs, hosts)
    make_users(d / mf.link.certs, mf)
    assert check_certs(d / mf.link.certs, hosts) == []
    assert any("does not name the host's address" in p for p in check_certs(d / mf.link.certs,
                                                                            {**hosts, "robot": "10.9.9.9"}))
    plan = plan_host(mf, d, "base", tmp_path / "run", REGISTRY)
    assert plan.router["connect"]["endpoints"] == [link]
    assert plan.router["scouting"]["multicast"]["enabled"] is False
    robot_plan = plan_host(mf, d, "robot", tmp_path / "run-robot", REGISTRY)
    assert robot_plan.router["listen"]["endpoints"] == ["tcp/127.0.0.1:7450", link]


def _catavs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "catavs.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("address", "message"), [("192.168.1", "hosts.robot.address: endpoint 'tcp/192.168.1:7447' "
                                                                 "refused"),
                                                  ("::", "wildcard"), ("robot_1", "host name")])
def test_a_bad_manifest_address_is_one_line(tmp_path, address, message):
    r = _catavs("deploy", "check", str(_manifest(tmp_path, address, "10.77.0.2")))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_zenoh_config_file_with_a_real_address_is_accepted_and_garbage_refused(tmp_path):
    from catavs.deploy.zenoh_configs import read_client_config

    cfg = {"mode": "client", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
           "listen": {"endpoints": []}, "connect": {"endpoints": ["tcp/[fd00::2]:7447", "quic/robot.lab:7447"]}}
    good = tmp_path / "good.json5"
    good.write_text(json.dumps(cfg))
    assert json.loads(read_client_config(good))["connect"]["endpoints"] == cfg["connect"]["endpoints"]
    cfg["connect"]["endpoints"] = ["tcp/robot.lab"]
    bad = tmp_path / "bad.json5"
    bad.write_text(json.dumps(cfg))
    r = _catavs("service", "tracker", "--zenoh-config", str(bad))
    assert r.returncode == 2 and "no :<port>" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_launch_file_with_a_bad_robot_address_is_one_line(tmp_path):
    launch = {"name": "x", "params": {"scenario": "arm-eye-in-hand"},
              "services": [{"name": "simulator", "service": "simulator",
                            "params": {"mode": "realtime", "driver": "ros2",
                                       "ros2": {"connect": ["tcp/192.168.1.300:7447"]}}}]}
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump(launch))
    r = _catavs("up", str(path))
    assert r.returncode == 2 and "192.168.1.300" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
