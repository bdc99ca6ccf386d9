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
from catavs.deploy.example import example_manifest, write_manifest
from catavs.deploy.host import plan_host
from catavs.deploy.manifest import check_manifest, load_manifest
from catavs.deploy.netns import ADDRESSES, Deployment, NetnsPair, skip_reason
from catavs.errors import CatavsError
from catavs.recording import read_run
from catavs.services import REGISTRY

manifest_dict = example_manifest


def catavs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "catavs.cli", *args], capture_output=True, text=True, timeout=120)


# --- the manifest, without a network --------------------------------------------------------------------
def test_the_example_checks_once_its_certificates_are_made(tmp_path):
    path = write_manifest(tmp_path, certs=False)
    bad = catavs("deploy", "check", str(path))
    assert bad.returncode == 2 and "ca.pem: missing" in bad.stderr and "Traceback" not in bad.stderr
    assert "robot-sessions.yaml: missing" in bad.stderr
    # next to the manifest, where link.certs says (by default certs make writes to ~/.config/catavs/certs/)
    assert catavs("certs", "make", str(path), "--out", str(tmp_path / "certs")).returncode == 0
    good = catavs("deploy", "check", str(path))
    assert good.returncode == 0, good.stderr
    assert "ok (7 services on 2 hosts" in good.stdout


def test_check_names_a_service_placed_nowhere_and_topics_nobody_publishes(tmp_path):
    m = manifest_dict()
    m["hosts"]["base"]["services"] = [s for s in m["hosts"]["base"]["services"] if s["service"] != "features"]
    m["link"]["topics"].append("catavs/arm/nobody/*")
    mf, base = load_manifest(write_manifest(tmp_path, m))
    problems = check_manifest(mf, base, REGISTRY)
    assert any("service features is placed nowhere" in p for p in problems)
    assert any("catavs/arm/tracker/* (subscribed by controller-arm)" in p or "features/s (subscribed by" in p
               for p in problems)
    assert any("link.topics: catavs/arm/nobody/* is published by nobody" in p for p in problems)


def test_check_names_a_topic_that_must_cross_but_is_not_listed(tmp_path):
    m = manifest_dict()
    m["link"]["topics"] = ["catavs/arm/sim/*", "catavs/arm/controller/*"]  # the images cannot reach the tracker
    mf, base = load_manifest(write_manifest(tmp_path, m))
    problems = check_manifest(mf, base, REGISTRY)
    assert any("topic catavs/arm/camera/image: camera on the robot publishes it for tracker on the base, but "
               "link.topics does not let it cross" in p for p in problems)


def test_check_refuses_a_driver_on_the_base(tmp_path):
    m = manifest_dict()
    sim = m["hosts"]["robot"]["services"].pop(1)
    m["hosts"]["base"]["services"].append(sim)
    mf, base = load_manifest(write_manifest(tmp_path, m))
    assert any("simulator (simulator) runs on the base" in p for p in check_manifest(mf, base, REGISTRY))


@pytest.mark.parametrize("change, message", [
    ({"hosts": {"robot": {"address": "192.168.1", "services": []}, "base": {"address": "10.77.0.2"}}},
     "hosts.robot.address: endpoint 'tcp/192.168.1:7447' refused"),
    ({"hosts": {"robot": {"address": "0.0.0.0", "services": []}, "base": {"address": "10.77.0.2"}}},
     "wildcard"),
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


def _grouped(groups: dict[str, dict]) -> dict:
    """The example with fields added to named services (``{name: {"process": ...}}``)."""
    m = manifest_dict()
    for spec in m["hosts"].values():
        for e in spec["services"]:
            e.update(groups.get(e["name"], {}))
    return m


@pytest.mark.parametrize("groups, message", [
    ({"camera": {"process": "eyes"}, "tracker": {"process": "eyes"}}, "process group 'eyes' is on both hosts"),
    ({"tracker": {"process": "features"}}, "process group 'features' is named like a service"),
    ({"tracker": {"process": "link-base"}}, "named like a service or a reserved user"),
    ({"features": {"process": "p", "restart": {"max_restarts": 1}}, "tracker": {"process": "p"}},
     "different restart policies"),
    ({"recorder": {"process": "p"}, "tracker": {"process": "p"}}, "cannot join a process group"),
])
def test_bad_process_groups_are_one_line_errors(tmp_path, groups, message):
    path = write_manifest(tmp_path, _grouped(groups), certs=False)
    r = catavs("deploy", "check", str(path))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_process_group_on_the_base_checks_and_runs_as_one_session(tmp_path):
    m = _grouped({n: {"process": "pipeline"} for n in ("tracker", "features", "controller-arm")})
    mf, base = load_manifest(write_manifest(tmp_path, m))
    assert check_manifest(mf, base, REGISTRY) == []
    plan = plan_host(mf, base, "base", tmp_path / "run", REGISTRY)
    assert set(plan.clients) == {"pipeline", "recorder", "supervisor-base"}
    assert plan.clients["pipeline"]["transport"]["auth"]["usrpwd"]["user"] == "pipeline"
    # the launch runs the three as one child, which logs in with the group's config
    from catavs.runtime.launch import Launch

    lx = Launch(plan.launch, client_configs=plan.service_client_files())
    (group,) = [p for p in lx.procs if p.group]
    cmd = lx.command(group)
    assert group.names == ["tracker", "features", "controller-arm"]
    assert cmd[cmd.index("--zenoh-config") + 1] == str(plan.client_files()["pipeline"])
    robot = plan_host(mf, base, "robot", tmp_path / "run-robot", REGISTRY)  # the robot's router knows no group
    assert "pipeline" not in robot.clients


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
    passwords = [p for h in ("robot", "base") for p in
                 yaml.safe_load((tmp_path / "certs" / f"{h}-sessions.yaml").read_text()).values()]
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
    plan = plan_host(mf, base, "base", tmp_path / "run", REGISTRY)
    acl = plan.router["access_control"]
    rules = {r["id"]: r for r in acl["rules"]}
    may_put = {p["subjects"][0]: [k for rid in p["rules"] if rid.startswith("put-") for k in rules[rid]["key_exprs"]]
               for p in acl["policies"]}
    command = "catavs/arm/controller/command"
    assert [s for s, keys in may_put.items() if command in keys] == ["local-controller-arm"]


def test_manifest_refuses_bad_link_topics_and_reserved_or_nested_service_names(tmp_path):
    m = manifest_dict()
    m["link"]["topics"].append("catavs//sim")
    with pytest.raises(CatavsError, match="not a Zenoh key expression"):
        load_manifest(write_manifest(tmp_path / "a", m, certs=False))
    for name in ("link-base", "supervisor-robot", "a/b"):
        m = manifest_dict()
        m["hosts"]["base"]["services"][0]["name"] = name
        with pytest.raises(CatavsError, match="service names must be one key chunk"):
            load_manifest(write_manifest(tmp_path / "b", m, certs=False))


def test_check_wants_the_run_end_to_cross_and_refuses_a_plain_link(tmp_path):
    m = manifest_dict()
    m["link"]["topics"] = ["catavs/arm/camera/*", "catavs/arm/controller/*", "catavs/arm/sim/pose"]
    m["link"]["tls"] = False
    mf, base = load_manifest(write_manifest(tmp_path, m))
    problems = check_manifest(mf, base, REGISTRY)
    assert any("catavs/arm/sim/end must cross" in p for p in problems)
    assert any("link.tls is false" in p for p in problems)
    assert not any("link.tls is false" in p for p in check_manifest(mf, base, REGISTRY, allow_plain=True))


def test_secrets_are_private_and_looser_modes_are_reported(tmp_path):
    path = write_manifest(tmp_path)
    for f in (tmp_path / "certs").iterdir():
        if f.suffix in (".key", ".txt", ".yaml"):
            assert f.stat().st_mode & 0o777 == 0o600, f
    os.chmod(tmp_path / "certs" / "robot.key", 0o644)
    os.chmod(tmp_path / "certs" / "base-sessions.yaml", 0o640)
    mf, base = load_manifest(path)
    problems = check_manifest(mf, base, REGISTRY)
    assert any("robot.key: readable by others" in p for p in problems)
    assert any("base-sessions.yaml: readable by others" in p for p in problems)
    plan = plan_host(mf, base, "base", tmp_path / "run", REGISTRY)
    plan.write()
    for f in (tmp_path / "run" / "zenoh").iterdir():
        assert f.stat().st_mode & 0o777 == 0o600, f


@pytest.mark.parametrize("change, message", [
    ({"scouting": {"multicast": {"enabled": True}, "gossip": {"enabled": False}}}, "must be false"),
    ({"scouting": {"multicast": False}}, "expected an object"),
    ({"mode": "peer"}, "mode must be client or router"),
    ({"listen": None}, "listen/endpoints: expected an object"),
    ({"listen": {"endpoints": "tcp/127.0.0.1:1"}}, "listen/endpoints must be a list"),
    ({"listen": {"endpoints": ["tcp/0.0.0.0:7447"]}}, "a client does not listen"),
    ({"connect": {"endpoints": ["tcp/192.168.0.3"]}}, "refused"),
    ({"connect": {"endpoints": ["udp/192.168.0.3:7447"]}}, "refused"),
    ({"connect": {"endpoints": [7]}}, "must be a list of endpoint strings"),
    ({"plugins": {"rest": {"http_port": 8000}}}, "'plugins' is not allowed"),
    ({"transport": {"nonsense": 1}}, "Zenoh refuses it"),
])
def test_a_bad_zenoh_config_file_is_a_one_line_error(tmp_path, change, message):
    mf, base = load_manifest(write_manifest(tmp_path))
    cfg = plan_host(mf, base, "base", tmp_path / "run", REGISTRY).clients["tracker"]
    cfg.update(change)
    path = tmp_path / "bad.json5"
    path.write_text(json.dumps(cfg))
    r = catavs("service", "tracker", "--zenoh-config", str(path))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


# --- two hosts ------------------------------------------------------------------------------------------
needs_netns = pytest.mark.skipif(skip_reason() is not None, reason=f"network namespaces: {skip_reason()}")


@pytest.fixture
def pair():
    p = NetnsPair()
    yield p
    p.close()


def _messages(path: Path, topic: str):
    return [m for m in read_run(path) if m.topic == topic]


# deadlines only (the waits return as soon as what they wait for is seen): on a machine at load ~15 a
# deployment's nine Python processes take minutes to start, and a restart tens of seconds
START_S, RESTART_S, END_S = 900.0, 300.0, 900.0


def _long_run_manifest(tmp_path: Path, gain: float = 0.2) -> Path:
    """The example deployment, on a copy of arm-eye-in-hand whose run cannot end before a test's faults
    are done, however slow the machine: gain 0.2 instead of 0.5 (~2.5 times as many moving ticks,
    ~1200: the robot moves between the faults while the test looks for its next victim, so a gain of
    0.5 let the run converge before the last kill at load ~15) and a tick budget that the stopped
    ticks of six restarts cannot use up (the driver ticks at dt in real time, moving or stopped)."""
    from importlib import resources

    text = (resources.files("catavs") / "scenarios" / "arm-eye-in-hand.yaml").read_text(encoding="utf-8")
    assert "gain: {kind: constant, value: 0.5}" in text and "max_steps: 3000" in text
    text = text.replace("value: 0.5}", f"value: {gain}}}").replace("max_steps: 3000", "max_steps: 200000")
    scenario = tmp_path / "arm-eye-in-hand-slow.yaml"
    scenario.write_text(text, encoding="utf-8")
    return write_manifest(tmp_path, manifest_dict(params={"scenario": str(scenario)}))


@pytest.mark.slow  # a two-host deployment run, ~35 s
@needs_netns
def test_split_pipeline_converges(pair, tmp_path):
    from sockets import descendants, listening, sockets

    dep = Deployment(pair, write_manifest(tmp_path), tmp_path).start()
    dep.wait_step(20, timeout_s=START_S, watchdog="running")
    pids = [pid for proc in dep.procs.values() for pid in descendants(proc.pid)]
    audit = {pid: sockets(pid) for pid in pids}
    listeners = set().union(*(listening(pid) for pid in pids))
    codes = dep.wait(END_S)
    assert codes == {"robot": 0, "base": 0}, dep.output("robot") + dep.output("base")
    assert "run ended: converged" in dep.output("base")
    (end,) = _messages(tmp_path / "base" / "base.mcap", "catavs/arm/sim/end")
    assert end.data["converged"] is True
    # everything listed crossed: the base recorded the robot's images and truth, the robot the base's commands
    base = {t: len(_messages(tmp_path / "base" / "base.mcap", f"catavs/arm/{t}"))
            for t in ("camera/image", "sim/pose", "sim/state", "sim/command", "sim/view")}
    assert min(base.values()) > 100, base
    assert len(_messages(tmp_path / "robot" / "robot.mcap", "catavs/arm/controller/command")) > 100
    # every process of both hosts: TCP on 127.0.0.1 or the link's 10.77.0.1/2 only, no UDP (no scouting)
    assert len(audit) >= 2 + 2 + 7  # two deploy processes, two routers, seven services
    addresses = set().union(*(a for a, _ in audit.values()))
    assert addresses <= {"127.0.0.1", "10.77.0.1", "10.77.0.2", "0.0.0.0"}, addresses
    assert "10.77.0.1" in addresses and sum(udp for _, udp in audit.values()) == 0
    assert listeners == {"127.0.0.1", "10.77.0.1"}, listeners  # the routers' local ports and the link: no wildcard


@pytest.mark.slow  # a two-host deployment run, ~35 s
@needs_netns
def test_the_base_composed_in_one_process_converges(pair, tmp_path):
    """The base's tracker, features and controller as one process group: one child, one session
    logged in as the group, the group's ACL letting it put every member's topics (the commands reach
    the robot; the base's recorder has the sites, the features and the commands)."""
    m = manifest_dict()
    for e in m["hosts"]["base"]["services"]:
        if e["service"] != "recorder":
            e["process"] = "pipeline"
    dep = Deployment(pair, write_manifest(tmp_path, m), tmp_path).start()
    dep.wait_step(20, timeout_s=START_S, watchdog="running")
    group = dep.pid("base", "pipeline")
    assert group is not None and all(dep.pid("base", n) is None for n in ("tracker", "features", "controller-arm"))
    codes = dep.wait(END_S)
    assert codes == {"robot": 0, "base": 0}, dep.output("robot") + dep.output("base")
    (end,) = _messages(tmp_path / "base" / "base.mcap", "catavs/arm/sim/end")
    assert end.data["converged"] is True
    assert len(_messages(tmp_path / "robot" / "robot.mcap", "catavs/arm/controller/command")) > 100
    # what each member put went through the router's ACL for the group (the recorder subscribes to them all)
    put = {t: len(_messages(tmp_path / "base" / "base.mcap", f"catavs/arm/{t}"))
           for t in ("tracker/sites", "features/s", "controller/command")}
    assert min(put.values()) > 100, put


def _watchdog_story(robot_mcap: Path, timeout_s: float = 0.2, dt_s: float = 0.04):
    """(Watchdog events, executed commands by step) of the robot's black box, with the checks every
    stop must pass: before each stop the last command was held for at most the timeout's worth of
    ticks (this bounds ticks, not time: a stalled tick loop would hold a command longer unseen;
    the driver's stop latency in wall time is what catavs bench faults measures); from the stop to
    the next "running", every executed command is zero."""
    events = [m.data for m in _messages(robot_mcap, "catavs/arm/sim/watchdog")]
    cmds = {m.data["step"]: m.data for m in _messages(robot_mcap, "catavs/arm/sim/command")}
    vel = ("applied_v_x", "applied_v_y", "applied_v_z", "applied_w_x", "applied_w_y", "applied_w_z")
    max_holds = math.ceil(timeout_s / dt_s)
    for i, ev in enumerate(events):
        if ev["state"] != "stopped":
            continue
        resumed = next((e["step"] for e in events[i + 1:] if e["state"] == "running"), max(cmds) + 1)
        moving = [cmds[k] for k in range(ev["step"], resumed) if k in cmds and any(cmds[k][f] != 0 for f in vel)]
        assert not moving, f"the robot moved after the watchdog stopped it at step {ev['step']}: {moving[:2]}"
        before = [cmds[k] for k in range(ev["step"] - 1, -1, -1) if k in cmds]
        same = [(c["timestamp"], *(c[f] for f in vel)) for c in before]  # one command, held tick after tick
        held = 0
        for c in same[1:]:
            if c != same[0]:
                break
            held += 1
        assert held <= max_holds, f"the last command was held for {held} ticks (timeout: {max_holds})"
    return events, cmds


@pytest.mark.slow
@needs_netns
def test_a_cut_link_stops_the_robot_and_the_run_resumes_after(pair, tmp_path):
    dep = Deployment(pair, _long_run_manifest(tmp_path), tmp_path).start()
    try:
        dep.wait_step(80, timeout_s=START_S)
        t_cut = time.time_ns()
        pair.cut()
        cut_at = dep.robot_state()["step"]
        dep.wait_step(cut_at + 40, timeout_s=RESTART_S)  # 1.6 s of driver ticks without the base
        pair.restore()
        codes = dep.wait(END_S)
    finally:
        pair.restore()
        dep.stop()
    assert codes == {"robot": 0, "base": 0}, dep.output("robot") + dep.output("base")
    events, cmds = _watchdog_story(tmp_path / "robot" / "robot.mcap")
    stops = [e for e in events if e["state"] == "stopped" and e["wall_time_ns"] > t_cut]
    assert stops, events
    stop = stops[0]
    assert "no command for" in stop["reason"] or "controller-arm lost" in stop["reason"]
    # the robot's console says why it stopped (before, only its simulator.log did)
    assert f"robot stopped at step {stop['step']}: {stop['reason']}" in dep.output("robot"), dep.output("robot")
    assert any(e["state"] == "running" and e["step"] > stop["step"] for e in events), events
    (end,) = _messages(tmp_path / "robot" / "robot.mcap", "catavs/arm/sim/end")
    assert end.data["converged"] is True and end.data["steps"] > stop["step"]


def _wait_state(dep: Deployment, pred, timeout_s: float = RESTART_S) -> dict:
    """The driver's state once ``pred(state)`` holds (deadline-bounded poll of its state file)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = dep.robot_state()
        if st is not None and pred(st):
            return st
        assert all(p.poll() is None for p in dep.procs.values()), dep.output("robot")[-800:]
        time.sleep(0.05)  # poll interval of a deadline-bounded wait
    raise AssertionError(f"the driver's state did not get there in {timeout_s} s: {dep.robot_state()}")


@pytest.mark.slow
@needs_netns
def test_kill_9_of_each_service_in_turn_stops_the_robot_and_the_run_completes(pair, tmp_path):
    dep = Deployment(pair, _long_run_manifest(tmp_path), tmp_path).start()
    order = [("base", "tracker"), ("robot", "camera"), ("base", "features"), ("base", "controller-arm"),
             ("robot", "simulator"), ("base", "recorder")]
    killed = {}
    try:
        step = dep.wait_step(40, timeout_s=START_S)["step"]
        for host, name in order:
            pid = dep.pid(host, name)
            assert pid is not None, f"no process for {name}"
            stops = dep.robot_state()["stops"]  # the driver counts its watchdog's changes (a stop may be brief)
            os.kill(pid, signal.SIGKILL)
            killed[name] = (pid, time.time_ns())
            deadline = time.monotonic() + RESTART_S
            while (dep.pid(host, name) in (None, pid)) and time.monotonic() < deadline:
                time.sleep(0.05)  # poll interval of a deadline-bounded wait for the restart
            assert dep.pid(host, name) not in (None, pid), f"{name} was not restarted"
            if name != "recorder":  # the loop broke: the robot stops, then moves again once it is back
                _wait_state(dep, lambda st, n=stops: st["stops"] > n)  # however briefly (at load ~30 a poll missed it)
                step = _wait_state(dep, lambda st, n=stops: st["resumes"] > n)["step"]  # the resume after that stop
            step = dep.wait_step(step + 10, timeout_s=RESTART_S)["step"]
        codes = dep.wait(END_S)
    finally:
        dep.stop()
    assert codes == {"robot": 0, "base": 0}, dep.output("robot") + dep.output("base")
    for host, name in order:
        assert f"{name:20s} restarted" in dep.output(host), name
    events, _ = _watchdog_story(tmp_path / "robot" / "robot.mcap")
    times = [killed[name][1] for _, name in order] + [time.time_ns()]
    for i, (_, name) in enumerate(order[:-1]):  # each pipeline service's death stopped the robot before the next kill
        assert any(e["state"] == "stopped" and times[i] < e["wall_time_ns"] < times[i + 1] for e in events), name
    ends = _messages(tmp_path / "robot" / "robot.mcap", "catavs/arm/sim/end")
    assert ends and ends[-1].data["converged"] is True
    # the recorder killed with SIGKILL left a file that recovers; its successor finished a new one
    from catavs.recording import bag_info, bag_recover

    assert bag_info(tmp_path / "base" / "base.mcap")["finished"] is False
    rec = bag_recover(tmp_path / "base" / "base.mcap", tmp_path / "recovered.mcap")
    assert rec["messages"] > 0
    assert bag_info(tmp_path / "base" / "base.1.mcap")["finished"] is True


PROBE = [sys.executable, str(Path(__file__).resolve().parent / "zenoh_probe.py")]


class Routers:
    """The two routers of a deployment (``catavs router --zenoh-config``), no services."""

    def __init__(self, pair: NetnsPair, tmp: Path, m: dict) -> None:
        self.pair, self.tmp = pair, tmp
        mf, base = load_manifest(write_manifest(tmp, m))
        self.plans = {h: plan_host(mf, base, h, tmp / h, REGISTRY) for h in ("robot", "base")}
        self.procs = []
        for h, plan in self.plans.items():
            plan.write()
            (tmp / f"{h}-router.json").write_text(json.dumps(plan.router))
            self.procs.append(subprocess.Popen(pair.exec(h, [sys.executable, "-m", "catavs.cli", "router",
                                                              "--zenoh-config", str(tmp / f"{h}-router.json")]),
                                               stderr=subprocess.DEVNULL))
        try:
            for h in ("robot", "base"):
                deadline = time.monotonic() + START_S  # a deadline only (a loaded machine)
                while not self.connect(h, self.config(h, f"supervisor-{h}"))["ok"]:
                    assert time.monotonic() < deadline, f"the {h} router did not start"
                    time.sleep(0.1)  # retry interval of a deadline-bounded wait
        except BaseException:  # the fixture never yields: stop the routers here (they were left running)
            self.close()
            raise

    def config(self, host: str, session: str) -> Path:
        return self.plans[host].client_files()[session]

    def write_config(self, name: str, cfg: dict) -> Path:
        path = self.tmp / f"{name}.json5"
        path.write_text(json.dumps(cfg))
        return path

    def connect(self, host: str, config: Path) -> dict:
        out = subprocess.run(self.pair.exec(host, [*PROBE, "connect", str(config)]), capture_output=True, text=True,
                             timeout=RESTART_S)
        return json.loads(out.stdout.strip().splitlines()[-1])

    def subscribe(self, host: str, session: str, key: str, n: int, timeout_s: float) -> subprocess.Popen:
        proc = subprocess.Popen(self.pair.exec(host, [*PROBE, "sub", str(self.config(host, session)), key, str(n),
                                                      str(timeout_s)]), stdout=subprocess.PIPE, text=True)
        assert json.loads(proc.stdout.readline()) == {"ready": True}
        return proc

    def publish(self, host: str, session: str, key: str, rate_hz: int = 50) -> subprocess.Popen:
        """A session publishing on ``key`` until the returned process's stdin is closed."""
        proc = subprocess.Popen(self.pair.exec(host, [*PROBE, "pub", str(self.config(host, session)), key,
                                                      str(rate_hz), session]),
                                stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
        assert json.loads(proc.stdout.readline()) == {"matching": True}
        return proc

    def close(self) -> None:
        for p in self.procs:
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def routers(pair, tmp_path):
    m = manifest_dict()
    m["link"]["topics"] = ["catavs/arm/camera/*", "catavs/arm/controller/*", "catavs/arm/sim/end"]
    r = Routers(pair, tmp_path, m)
    yield r
    r.close()


def _received(proc: subprocess.Popen) -> list[dict]:
    out, _ = proc.communicate(timeout=RESTART_S)
    return [json.loads(line) for line in out.splitlines() if line.strip()]


@needs_netns
def test_a_client_without_a_valid_certificate_cannot_connect(routers, tmp_path):
    certs = tmp_path / "certs"
    make_certs(tmp_path / "intruder", ADDRESSES)  # another CA: same names, not trusted
    link = "tls/10.77.0.1:7447"

    def client(cert_dir: Path | None, name: str) -> Path:
        tls = {"root_ca_certificate": str(certs / "ca.pem"), "enable_mtls": True, "verify_name_on_connect": True}
        if cert_dir is not None:
            tls.update(connect_certificate=str(cert_dir / "base.pem"), connect_private_key=str(cert_dir / "base.key"))
        users = yaml.safe_load((certs / "base-sessions.yaml").read_text())
        return routers.write_config(name, {
            "mode": "client", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "connect": {"endpoints": [link]}, "transport": {"link": {"tls": tls},
                                                            "auth": {"usrpwd": {"user": "link-base",
                                                                                "password": users["link-base"]}}}})

    assert routers.connect("base", client(certs, "valid"))["ok"] is True  # the control: the base's own certificate
    for name, cert_dir in (("no-certificate", None), ("other-ca", tmp_path / "intruder")):
        result = routers.connect("base", client(cert_dir, name))
        assert result["ok"] is False, name


@needs_netns
def test_a_wrong_password_cannot_log_in(routers, tmp_path):
    cfg = json.loads(routers.config("base", "tracker").read_text())
    assert routers.connect("base", routers.config("base", "tracker"))["ok"] is True
    cfg["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
    assert routers.connect("base", routers.write_config("wrong", cfg))["ok"] is False


@needs_netns
def test_only_the_controller_can_command_the_robot(routers):
    key = "catavs/arm/controller/command"
    sub = routers.subscribe("robot", "simulator", key, 40, timeout_s=RESTART_S)
    # both publish at the same rate all along; an authenticated session that is not the controller is refused
    pubs = [routers.publish("base", "tracker", key), routers.publish("base", "controller-arm", key)]
    got = _received(sub)
    for p in pubs:
        p.communicate("")
    assert [g["from"] for g in got] == ["controller-arm"] * 40


@needs_netns
def test_only_listed_topics_cross_the_link(routers):
    sub = routers.subscribe("base", "supervisor-base", "catavs/arm/sim/pose,catavs/arm/sim/end", 40,
                            timeout_s=RESTART_S)
    pubs = [routers.publish("robot", "simulator", "catavs/arm/sim/pose"),  # not in link.topics
            routers.publish("robot", "simulator", "catavs/arm/sim/end")]
    got = _received(sub)
    for p in pubs:
        p.communicate("")
    assert {g["key"] for g in got} == {"catavs/arm/sim/end"} and len(got) == 40
