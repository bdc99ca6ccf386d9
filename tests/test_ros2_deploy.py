"""The second example manifest: a base station driving a ROS 2 robot that runs rmw_zenoh.
`deploy check` validates it (every service on the base, the driver ros2 reaching the robot's
rmw_zenohd in client mode, link.topics covering the driver's ROS 2 keys and @ros2_lv); the
dry run prints the rmw_zenohd config with its access-control rules, which Zenoh accepts. Nothing
connects anywhere (the example's addresses are RFC 5737 documentation addresses)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
import zenoh

import catavs.deploy

EXAMPLE = Path(catavs.deploy.__file__).parent / "examples" / "arm-ros2-robot.yaml"


def _catavs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "catavs.cli", *args], capture_output=True, text=True, timeout=120)


def _copy(tmp_path: Path, change=None) -> Path:
    m = yaml.safe_load(EXAMPLE.read_text(encoding="utf-8"))
    if change:
        change(m)
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(m), encoding="utf-8")
    return path


def _objects(text: str) -> list[dict]:
    dec, out, i = json.JSONDecoder(), [], 0
    while text[i:].strip():
        rest = text[i:].lstrip()
        obj, n = dec.raw_decode(rest)
        out.append(obj)
        i = len(text) - len(rest) + n
    return out


def test_the_ros2_example_checks_once_its_certificates_are_made(tmp_path):
    path = tmp_path / "m.yaml"
    shutil.copy(EXAMPLE, path)
    bad = _catavs("deploy", "check", str(path))
    assert bad.returncode == 2 and "ca.pem: missing" in bad.stderr and "Traceback" not in bad.stderr
    assert _catavs("certs", "make", str(path), "--out", str(tmp_path / "certs")).returncode == 0
    good = _catavs("deploy", "check", str(path))
    assert good.returncode == 0, good.stderr
    assert "ok (5 services on 2 hosts" in good.stdout
    dry = _catavs("deploy", str(path), "--dry-run", "--run-dir", str(tmp_path / "run"))
    assert dry.returncode == 0, dry.stderr
    robot, base = _objects(dry.stdout)
    rz = robot["rmw_zenohd_config"]
    zenoh.Config.from_json5(json.dumps(rz))  # Zenoh takes the robot's router config
    assert rz["mode"] == "router" and rz["scouting"]["multicast"]["enabled"] is False
    assert rz["listen"]["endpoints"] == ["tcp/192.0.2.10:7447", "tcp/127.0.0.1:7447"]
    ac = rz["access_control"]
    assert ac["default_permission"] == "deny"
    rules = {r["id"]: r for r in ac["rules"]}
    assert rules["base-data"]["key_exprs"] == ["0/ur/**"] and rules["base-graph"]["key_exprs"] == ["@ros2_lv/0/**"]
    (sim,) = [s for s in base["launch"]["services"] if s["service"] == "simulator"]
    assert sim["params"]["driver"] == "ros2" and sim["params"]["mode"] == "realtime"
    assert sim["params"]["ros2"]["connect"] == ["tcp/192.0.2.10:7447"]
    driver_zid = sim["params"]["ros2"]["zenoh_id"]
    assert {"id": "base-driver", "zids": [driver_zid]} in ac["subjects"]
    assert base["router"]["connect"]["endpoints"] == []  # the base's router links to nothing
    zenoh.Config.from_json5(json.dumps(base["router"]))
    r = _catavs("deploy", str(path), "--host", "robot")
    assert r.returncode == 2 and "catavs runs nothing there" in r.stderr.strip().splitlines()[-1]
    assert "Traceback" not in r.stderr


def _problems(tmp_path, change) -> list[str]:
    from catavs.deploy.certs import make_certs
    from catavs.deploy.manifest import check_manifest, load_manifest
    from catavs.deploy.users import make_users
    from catavs.services import REGISTRY

    mf, base = load_manifest(_copy(tmp_path, change))
    make_certs(base / mf.link.certs, {h: s.address for h, s in mf.hosts.items()})
    make_users(base / mf.link.certs, mf)
    return check_manifest(mf, base, REGISTRY)


def test_what_the_check_finds(tmp_path):
    def no_liveliness(m):
        m["link"]["topics"] = ["0/ur/**"]

    assert any("@ros2_lv/0/**" in p and "not covered" in p for p in _problems(tmp_path / "a", no_liveliness))

    def other_namespace(m):
        m["link"]["topics"] = ["0/other/**", "@ros2_lv/0/**"]

    found = _problems(tmp_path / "b", other_namespace)
    assert any("0/ur/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a3" in p for p in found), found

    def tls(m):
        m["link"]["tls"] = True

    assert any("link.tls" in p for p in _problems(tmp_path / "c", tls))

    def no_camera(m):
        del m["hosts"]["base"]["services"][3]["params"]["ros2"]["image_topic"]

    assert any("service camera is placed nowhere" in p for p in _problems(tmp_path / "d", no_camera))
    assert _problems(tmp_path / "e", None) == []


@pytest.mark.parametrize(("change", "message"), [
    (lambda m: m["hosts"]["robot"].update(services=[{"name": "camera", "service": "camera"}]),
     "a ROS 2 robot runs no catavs service"),
    (lambda m: m["hosts"]["base"].update(kind="ros2"), "only the robot can be a ROS 2 robot"),
    (lambda m: m["hosts"]["robot"].update(address="192.0.2"), "hosts.robot.address"),
    (lambda m: m["hosts"]["base"]["services"][3]["params"]["ros2"].update(namespace="ur"), "ROS namespace"),
])
def test_bad_ros2_manifests_are_one_line_errors(tmp_path, change, message):
    r = _catavs("deploy", "check", str(_copy(tmp_path, change)))
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
