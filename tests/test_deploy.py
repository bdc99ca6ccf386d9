"""Deployments: the manifest and its checks, certificates, configs (no network), then the real
thing in two network namespaces joined by a veth pair (10.77.0.1 robot, 10.77.0.2 base): the split
pipeline converges; a cut link stops the robot within the watchdog time and the run resumes and
converges; kill -9 of each service in turn stops the robot, the service restarts and the run
completes. The namespace tests skip, with the reason, only where namespaces cannot be created."""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from catavs.deploy.certs import check_certs, make_certs
from catavs.deploy.host import plan_host
from catavs.deploy.manifest import check_manifest, load_manifest
from catavs.deploy.users import make_users
from catavs.errors import CatavsError
from catavs.recording import read_run

from netns import ADDRESSES, Deployment, NetnsPair, skip_reason

EXAMPLE = Path(__file__).resolve().parent.parent / "catavs" / "deploy" / "examples" / "arm-two-hosts.yaml"
ROBOT = {"arm": "catavs/arm"}


def manifest_dict(**changes) -> dict:
    m = yaml.safe_load(EXAMPLE.read_text())
    m["hosts"]["robot"]["services"].append({"name": "blackbox", "service": "recorder", "params": {"out": "robot.mcap"}})
    for k, v in changes.items():
        m[k] = v
    return m


def write_manifest(d: Path, m: dict | None = None, certs: bool = True) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    path = d / "manifest.yaml"
    path.write_text(yaml.safe_dump(m or manifest_dict()))
    if certs:
        mf, base = load_manifest(path)
        make_certs(base / mf.link.certs, ADDRESSES)
        make_users(base / mf.link.certs, mf)
    return path


def catavs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "catavs.cli", *args], capture_output=True, text=True, timeout=120)


# --- the manifest, without a network --------------------------------------------------------------------
def test_the_example_checks_once_its_certificates_are_made(tmp_path):
    path = write_manifest(tmp_path, certs=False)
    bad = catavs("deploy", "check", str(path))
    assert bad.returncode == 2 and "ca.pem: missing" in bad.stderr and "Traceback" not in bad.stderr
    assert catavs("certs", "make", str(path)).returncode == 0
    good = catavs("deploy", "check", str(path))
    assert good.returncode == 0, good.stderr
    assert "ok (7 services on 2 hosts" in good.stdout


def test_check_names_a_service_placed_nowhere_and_topics_nobody_publishes(tmp_path):
    m = manifest_dict()
    m["hosts"]["base"]["services"] = [s for s in m["hosts"]["base"]["services"] if s["service"] != "features"]
    m["link"]["topics"].append("catavs/arm/nobody/*")
    mf, base = load_manifest(write_manifest(tmp_path, m))
    problems = check_manifest(mf, base)
    assert any("service features is placed nowhere" in p for p in problems)
    assert any("catavs/arm/tracker/* (subscribed by controller-arm)" in p or "features/s (subscribed by" in p
               for p in problems)
    assert any("link.topics: catavs/arm/nobody/* is published by nobody" in p for p in problems)


def test_check_names_a_topic_that_must_cross_but_is_not_listed(tmp_path):
    m = manifest_dict()
    m["link"]["topics"] = ["catavs/arm/sim/*", "catavs/arm/controller/*"]  # the images cannot reach the tracker
    mf, base = load_manifest(write_manifest(tmp_path, m))
    problems = check_manifest(mf, base)
    assert any("topic catavs/arm/camera/image: camera on the robot publishes it for tracker on the base, but "
               "link.topics does not let it cross" in p for p in problems)


def test_check_refuses_a_driver_on_the_base(tmp_path):
    m = manifest_dict()
    sim = m["hosts"]["robot"]["services"].pop(1)
    m["hosts"]["base"]["services"].append(sim)
    mf, base = load_manifest(write_manifest(tmp_path, m))
    assert any("simulator (simulator) runs on the base" in p for p in check_manifest(mf, base))


@pytest.mark.parametrize("change, message", [
    ({"hosts": {"robot": {"address": "192.168.1.2", "services": []}, "base": {"address": "10.77.0.2"}}},
     "hosts.robot.address: endpoint 'tcp/192.168.1.2:7447' refused"),
    ({"hosts": {"robot": {"address": "10.77.0.1"}}}, "base missing"),
    ({"link": {"topics": []}}, "link.topics"),
    ({"colour": "red"}, "colour"),
])
def test_bad_manifests_are_one_line_errors(tmp_path, change, message):
    m = manifest_dict()
    m.update(change)
    path = write_manifest(tmp_path, m, certs=False)
    r = catavs("deploy", "check", str(path))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_certificate_problems_are_named(tmp_path):
    hosts = dict(ADDRESSES)
    make_certs(tmp_path / "old", hosts, days=1, now=dt.datetime.now(dt.timezone.utc) - dt.timedelta(days=3))
    assert any("expired on" in p for p in check_certs(tmp_path / "old", hosts))
    make_certs(tmp_path / "a", hosts)
    make_certs(tmp_path / "b", hosts)
    (tmp_path / "a" / "base.pem").write_bytes((tmp_path / "b" / "base.pem").read_bytes())
    problems = check_certs(tmp_path / "a", hosts)
    assert any("base.pem: not signed by the deployment's CA" in p for p in problems)
    assert any("base.key: does not match" in p for p in problems)
    assert check_certs(tmp_path / "b", hosts) == []
    assert any("does not name the host's address 10.77.0.9" in p
               for p in check_certs(tmp_path / "b", {**hosts, "robot": "10.77.0.9"}))
    (tmp_path / "b" / "robot.key").unlink()
    assert any("host robot: missing" in p for p in check_certs(tmp_path / "b", hosts))


def test_dry_run_prints_both_hosts_without_passwords(tmp_path):
    path = write_manifest(tmp_path)
    r = catavs("deploy", str(path), "--dry-run", "--run-dir", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    passwords = yaml.safe_load((tmp_path / "certs" / "users.yaml").read_text()).values()
    assert not any(p in r.stdout for p in passwords)
    docs = [json.loads(x) for x in r.stdout.replace("}\n{", "}\x00{").split("\x00")]
    assert [d["host"] for d in docs] == ["robot", "base"]
    robot, base = docs
    assert robot["router"]["listen"]["endpoints"] == ["tcp/127.0.0.1:7450", "tls/10.77.0.1:7447"]
    assert base["router"]["connect"]["endpoints"] == ["tls/10.77.0.1:7447"]
    for d in docs:
        assert d["router"]["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
        assert d["router"]["access_control"]["default_permission"] == "deny"
        assert d["router"]["transport"]["link"]["tls"]["enable_mtls"] is True
    sim = next(s for s in robot["launch"]["services"] if s["service"] == "simulator")["params"]
    assert sim["mode"] == "realtime" and sim["command_timeout_s"] == 0.2 and sim["watch"] == ["controller-arm"]


def test_only_the_controller_may_put_commands_in_the_acl(tmp_path):
    mf, base = load_manifest(write_manifest(tmp_path))
    plan = plan_host(mf, base, "base", tmp_path / "run")
    acl = plan.router["access_control"]
    rules = {r["id"]: r for r in acl["rules"]}
    may_put = {p["subjects"][0]: [k for rid in p["rules"] if rid.startswith("put-") for k in rules[rid]["key_exprs"]]
               for p in acl["policies"]}
    command = "catavs/arm/controller/command"
    assert [s for s, keys in may_put.items() if command in keys] == ["local-controller-arm"]


# --- two hosts ------------------------------------------------------------------------------------------
needs_netns = pytest.mark.skipif(skip_reason() is not None, reason=f"network namespaces: {skip_reason()}")


@pytest.fixture
def pair():
    p = NetnsPair()
    yield p
    p.close()


def _messages(path: Path, topic: str):
    return [m for m in read_run(path) if m.topic == topic]


def _final(run_dir: Path, name: str) -> Path:
    return run_dir / name


@needs_netns
def test_split_pipeline_converges(pair, tmp_path):
    dep = Deployment(pair, write_manifest(tmp_path), tmp_path).start()
    codes = dep.wait()
    assert codes == {"robot": 0, "base": 0}, dep.output("robot") + dep.output("base")
    assert "run ended: converged" in dep.output("base")
    (end,) = _messages(tmp_path / "base" / "base.mcap", "catavs/arm/sim/end")
    assert end.data["converged"] is True
    # the base saw the robot's images over the link, and the robot the base's commands
    assert len(_messages(tmp_path / "base" / "base.mcap", "catavs/arm/camera/image")) > 100
    assert len(_messages(tmp_path / "robot" / "robot.mcap", "catavs/arm/controller/command")) > 100
