"""A newcomer's first hour (issue 16): a help that imports nothing, errors that point at the typo,
plausible units, one port story, secrets outside the source tree, the IK damping diagnostic."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from catavs.runtime.config import free_port
from catavs.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CATAVS = [sys.executable, "-m", "catavs.cli"]
#: a source path of any language with its line: "x.rs:447", "File "x.py", line 3", "/a/b.py:12:"
SOURCE_PATH = re.compile(r"\.(rs|py|c|cc|cpp|h|hpp)(:\d+|\", line \d+)")


def run(*args: str, env: dict | None = None, cwd: Path | None = None, timeout: float = 300):
    return subprocess.run([*CATAVS, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env={**os.environ, **(env or {})})


def one_line_error(proc, needle: str) -> str:
    """The run exited 2 with exactly one error line naming ``needle``: no traceback, no source path;
    anything else on stderr is a one-line ``catavs: warning:``."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert not SOURCE_PATH.search(proc.stderr), proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("catavs: error: ")]
    assert len(errors) == 1, proc.stderr
    assert all(ln.startswith(("catavs: error: ", "catavs: warning: ")) for ln in lines), proc.stderr
    assert needle in errors[0], errors[0]
    return errors[0]


def _scenario_file(tmp_path: Path, edit) -> Path:
    doc = yaml.safe_load((ROOT / "catavs/scenarios/arm-eye-in-hand.yaml").read_text())
    edit(doc)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


# --- start-up ---------------------------------------------------------------------------------

def test_help_imports_no_command_module_nor_heavy_library():
    code = ("import sys\nfrom catavs.cli.main import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('MODULES', ' '.join(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert "scenarios" in out.stdout and "topic" in out.stdout  # the commands are listed
    mods = set(out.stdout.rsplit("MODULES", 1)[1].split())
    loaded_cli = {m for m in mods if m.startswith("catavs.cli.")}
    assert loaded_cli <= {"catavs.cli.main", "catavs.cli.lazy", "catavs.cli.warn"}, loaded_cli
    for heavy in ("numpy", "zenoh", "matplotlib", "pydantic", "scipy", "catavs.services", "catavs.runtime"):
        assert heavy not in mods, heavy


def test_version_and_flags_without_a_value():
    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == "catavs 0.1.0"
    helptext = run("up", "--help").stdout
    assert "--until-end" in helptext and "<bool>" not in helptext


def test_every_listed_command_loads():
    from catavs.cli.lazy import load_command
    from catavs.cli.main import COMMANDS

    for name, (target, short) in COMMANDS.items():
        assert short and load_command(name, target).name == name


# --- errors that point at the cause -----------------------------------------------------------

def test_misspelled_scenario_field_is_named_with_a_suggestion(tmp_path):
    p = _scenario_file(tmp_path, lambda d: d.update(displacment=d.pop("displacement")))
    line = one_line_error(run("sim", str(p)), "displacment: unknown field")
    assert "did you mean displacement?" in line and "(and" not in line  # the missing twin is the same cause


def test_misspelled_nested_field_is_named_with_a_suggestion(tmp_path):
    p = _scenario_file(tmp_path, lambda d: d["control"].update(gian=d["control"].pop("gain")))
    one_line_error(run("sim", str(p)), "control.gian: unknown field (did you mean control.gain?)")


def test_misspelled_launch_field_and_service_parameter(tmp_path):
    doc = yaml.safe_load((ROOT / "catavs/launch/arm-eye-in-hand.yaml").read_text())
    doc["servics"] = doc.pop("services")
    p = tmp_path / "l.yaml"
    p.write_text(yaml.safe_dump(doc))
    one_line_error(run("up", str(p)), "servics: unknown field (did you mean services?)")
    doc["services"] = doc.pop("servics")
    doc["namspace"] = doc.pop("namespace")  # optional: suggested from the model's fields
    p.write_text(yaml.safe_dump(doc))
    one_line_error(run("up", str(p)), "namspace: unknown field (did you mean namespace?)")
    m = yaml.safe_load((ROOT / "catavs/deploy/examples/arm-two-hosts.yaml").read_text())
    m["hosts"]["robot"]["local_prot"] = m["hosts"]["robot"].pop("local_port")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(m))
    one_line_error(run("deploy", "check", str(tmp_path / "m.yaml")),
                   "hosts.robot.local_prot: unknown field (did you mean hosts.robot.local_port?)")
    one_line_error(run("service", "camera", "--set", "fromat=jpeg"), "fromat: unknown field (did you mean format?)")
    one_line_error(run("up", "catavs/launch/arm-eye-in-hand.yaml", "camra.format:=jpeg", cwd=ROOT),
                   "no service 'camra' in the launch (did you mean camera.format?)")


def test_dt_in_milliseconds_is_an_error(tmp_path):
    p = _scenario_file(tmp_path, lambda d: d["control"].update(dt_s=40))
    one_line_error(run("sim", str(p)), "control.dt_s: 40 s per step is implausible")


def test_radians_in_a_degree_field_are_a_one_line_warning(tmp_path):
    p = _scenario_file(tmp_path, lambda d: d["displacement"].update(rotation_deg=[0.45, 0.38, -0.79]))
    proc = run("sim", str(p), "--max-steps", "1", "--json")
    assert proc.returncode in (0, 1), proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(warnings) == 1 and warnings[0].startswith("catavs: warning: "), proc.stderr
    assert "displacement.rotation_deg" in warnings[0] and "radians" in warnings[0]
    assert not SOURCE_PATH.search(proc.stderr)
    # the built-in scenarios' angles raise no warning
    import warnings as w

    from catavs.scenario import builtin_names

    with w.catch_warnings():
        w.simplefilter("error")
        for name in builtin_names():
            load_scenario(name)


def test_truncated_recording_is_one_line(tmp_path):
    src = ROOT / "datasets/pioneer-para.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:3000])  # cut inside its first chunk
    one_line_error(run("play", str(cut), "--port", str(free_port())), f"{cut}: no complete message")
    one_line_error(run("reprocess", str(cut)), f"{cut}: no scenario message")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    one_line_error(run("bag", "info", str(empty)), str(empty))


def test_no_router_is_one_line_without_a_rust_path(tmp_path):
    """Each verb waits its full connect deadline (3 s) for a router that is not there: the three
    run side by side (threads, each its own process), each checked as before."""
    from concurrent.futures import ThreadPoolExecutor

    port = str(free_port())
    verbs = (("topics", "--duration", "0.1"), ("status",), ("echo", "catavs/**", "-n", "1"))
    with ThreadPoolExecutor(len(verbs)) as pool:
        procs = list(pool.map(lambda verb: run(*verb, "--port", port), verbs))
    for proc in procs:
        one_line_error(proc, f"tcp/127.0.0.1:{port}")


def test_clean_message_strips_source_paths():
    from catavs.errors import clean_message

    text = ("no router (Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at "
            "/root/.cargo/git/checkouts/zenoh-9c59/cc83980/zenoh/src/net/runtime/orchestrator.rs:447.)")
    assert clean_message(text) == "no router (Unable to connect to any of [Single(tcp/127.0.0.1:1)])"
    assert clean_message('File "/a/b.py", line 3, in f: boom') == "in f: boom"


# --- discoverable parameters -----------------------------------------------------------------

def test_service_help_lists_its_set_keys():
    proc = run("service", "camera", "--help")
    assert proc.returncode == 0, proc.stderr
    for text in ("jpeg_quality", "int (>= 1, <= 100)", "90", "source", "video:PATH", "raw|jpeg|png"):
        assert text in proc.stdout, text
    one_line_error(run("service", "camra", "--help"), "unknown service 'camra' (did you mean camera?)")


def test_launch_arguments():
    from catavs.cli.launch import apply_launch_args
    from catavs.errors import CatavsError
    from catavs.runtime.launch import load_launch
    from catavs.services import REGISTRY

    launch = load_launch(ROOT / "catavs/launch/arm-eye-in-hand.yaml", REGISTRY)
    out = apply_launch_args(launch, ["seed:=3", "camera.format:=jpeg", "router.port:=7500",
                                     "simulator.max_steps:=10"], "test")
    assert out.params["seed"] == 3 and out.router.port == 7500
    by = {s.name: s for s in out.services}
    assert by["camera"].params["format"] == "jpeg" and by["simulator"].params["max_steps"] == 10
    for bad in ("seed=3", "camera.format:=bmp", "nosuch.x:=1"):
        with pytest.raises(CatavsError):
            apply_launch_args(launch, [bad], "test")


# --- one port story ----------------------------------------------------------------------------

def test_registry_resolves_the_newest_live_run(tmp_path, monkeypatch):
    from catavs.cli import ports

    monkeypatch.setenv("CATAVS_RUN_REGISTRY", str(tmp_path))
    assert ports.resolve(None, None) == (ports.DEFAULT_PORT, None)
    (tmp_path / "999999999.json").write_text(json.dumps({"pid": 999999999, "port": 1, "started": 1e12}))
    with ports.Registered(7600, "test", "ns"):
        assert ports.resolve(None, None) == (7600, "ns")  # the dead entry is skipped
        assert ports.resolve(7700, None) == (7700, None)  # --port wins
        assert ports.resolve(None, "other") == (7600, "other")
    assert not (tmp_path / "999999999.json").exists()  # and removed
    assert ports.resolve(None, None) == (ports.DEFAULT_PORT, None)


@pytest.mark.slow
def test_topic_list_finds_the_run_of_up_without_a_port(tmp_path):
    env = {"CATAVS_RUN_REGISTRY": str(tmp_path / "registry")}
    rec = tmp_path / "up.mcap"
    up = subprocess.Popen([*CATAVS, "up", "catavs/launch/arm-eye-in-hand.yaml", "--until-end", "--json",
                           "simulator.max_steps:=400", f"recorder.out:={rec}"], cwd=ROOT,
                          env={**os.environ, **env}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        topics: list = []
        while time.monotonic() < deadline and up.poll() is None:
            proc = run("topic", "list", "--duration", "1.5", "--json", env=env, cwd=ROOT)
            if proc.returncode == 0:
                topics = [r["topic"] for r in json.loads(proc.stdout)]
                if "catavs/arm/controller/command" in topics:
                    break
            time.sleep(1.0)  # the services are still starting: poll again
        assert "catavs/arm/controller/command" in topics and "catavs/arm/sim/state" in topics, topics
        params = run("param", "get", "camera", "format", env=env, cwd=ROOT)
        assert params.returncode == 0 and json.loads(params.stdout) == "raw", params.stderr
        echo = run("topic", "echo", "catavs/arm/sim/state", "-n", "2", "--json", env=env, cwd=ROOT)
        lines = echo.stdout.splitlines()
        assert echo.returncode == 0 and len(lines) == 2, echo.stderr
        assert all(json.loads(ln)["key"] == "catavs/arm/sim/state" for ln in lines)
        out, err = up.communicate(timeout=600)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert out.strip(), err[-3000:]
    summary = json.loads(out)
    assert summary["steps"] and summary["router"].startswith("tcp/127.0.0.1:"), err
    assert str(rec) in summary["recording"][0] and "teach" in summary["phases_s"], summary
    assert not list((tmp_path / "registry").glob("*.json"))  # deregistered at the end


# --- secrets outside the source tree -----------------------------------------------------------

def test_certs_make_refuses_the_work_tree_and_writes_per_user(tmp_path):
    env = {"XDG_CONFIG_HOME": str(tmp_path / "config")}
    manifest = "catavs/deploy/examples/arm-two-hosts.yaml"
    one_line_error(run("certs", "make", manifest, "--out", str(ROOT / "catavs/deploy/examples/certs"), env=env,
                       cwd=ROOT), "inside the git work tree")
    assert not (ROOT / "catavs/deploy/examples/certs").exists()
    proc = run("certs", "make", manifest, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "config/catavs/certs/arm-two-hosts/ca.key").is_file()
    check = run("deploy", "check", manifest, env=env, cwd=ROOT)  # deploy finds them there
    assert check.returncode == 0, check.stderr
    gitignore = (ROOT / ".gitignore").read_text().splitlines()
    assert "catavs/deploy/examples/certs/" in gitignore


# --- the damped inverse kinematics is visible -------------------------------------------------

def test_damped_steps_are_reported_and_counted():
    from catavs.sim.arm import SimulatedArm, ur10

    arm = ur10()
    q_wrist_singular = np.radians([10.0, -80.0, 70.0, -60.0, 0.0, 20.0])  # q5 = 0: wrist singularity
    rep = SimulatedArm(arm, q_wrist_singular).apply_tool_twist(np.array([0.01, 0, 0, 0, 0, 0.05]), dt=1e-3)
    assert rep.damped and rep.smallest_singular_value < 0.05
    q_nice = np.radians([10.0, -80.0, 70.0, -60.0, -90.0, 20.0])
    rep = SimulatedArm(arm, q_nice).apply_tool_twist(np.array([0.01, 0, 0, 0, 0, 0.05]), dt=1e-3)
    assert not rep.damped and rep.smallest_singular_value > 0.05


def test_twist_mismatch_marks_the_steps_off_the_command():
    import dataclasses

    from catavs.runner import simulate
    from catavs.runner.arm import TWIST_TOLERANCE

    sc = load_scenario("arm-eye-in-hand")
    sc = sc.model_copy(update={"control": sc.control.model_copy(update={"max_steps": 6})})
    r = simulate(sc, "exact")
    assert r.summary()["twist_mismatch_steps"] == int(np.count_nonzero(r.twist_mismatch))
    off = r.twist_commanded.copy()
    off[2] *= 1 + 2 * TWIST_TOLERANCE  # step 3 applied 10 % more than commanded
    off[4] *= 1 + 0.5 * TWIST_TOLERANCE  # step 5 within the tolerance
    r2 = dataclasses.replace(r, twist_applied=off)
    assert list(np.flatnonzero(r2.twist_mismatch)) == [2]
    assert r2.summary()["twist_mismatch_steps"] == 1
    assert abs(r2.summary()["max_twist_deviation"] - 2 * TWIST_TOLERANCE) < 1e-12


# --- play: pause, resume, step ------------------------------------------------------------------

def test_replay_control_pauses_steps_and_resumes():
    import threading

    from catavs.runtime.replay import ReplayControl

    c = ReplayControl()
    assert c.gate() is False  # running: no wait
    c.step()  # pause with one step credit: the next gate passes at once, the one after blocks
    assert c.paused and c.gate() is True
    passed = threading.Event()
    t = threading.Thread(target=lambda: (c.gate(), passed.set()))
    t.start()
    assert not passed.wait(0.3)  # blocked while paused
    c.step()
    assert passed.wait(5.0)  # one step let it through
    t.join()
    stop = threading.Event()
    t = threading.Thread(target=lambda: c.gate(stop))
    t.start()
    stop.set()  # a stop wakes a paused gate
    t.join(5.0)
    assert not t.is_alive()
    assert c.toggle() is False and c.gate() is False  # resumed


def test_play_paused_sends_one_message_per_step():
    import threading

    from catavs.runtime import RouterProcess
    from catavs.runtime.replay import ReplayControl, replay

    data = ROOT / "datasets/pioneer-para.mcap"
    control, stop, third = ReplayControl(), threading.Event(), threading.Event()
    control.toggle()  # start paused
    for _ in range(3):
        control.step()  # three steps: three messages, then it waits
    with RouterProcess() as router:
        sent: list = []
        player = threading.Thread(target=lambda: sent.append(replay(
            data, router.port, rate=0, topics=["catavs/pioneer/sim/state"], control=control, stop_event=stop,
            progress=lambda i, n: third.set() if i >= 3 else None)))
        player.start()
        assert third.wait(60.0)
        assert not player.join(1.0) and player.is_alive()  # paused after the third, not finished
        stop.set()
        player.join(30.0)
    assert sent and sent[0].total == 3


@pytest.mark.slow
def test_record_all_with_duration_and_split(tmp_path):
    """record -a --duration --max-bag-size: stops by itself, splits, every message in some file."""
    from catavs.recording import read_run
    from catavs.runtime import RouterProcess
    from catavs.runtime.replay import replay

    data = ROOT / "datasets/pioneer-para.mcap"
    with RouterProcess() as router:
        rec = subprocess.Popen([*CATAVS, "record", "-a", "-o", str(tmp_path), "--duration", "25",
                                "--max-bag-size", "0.2", "--port", str(router.port)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # wait until the recorder's liveliness token is up, then send a dataset through
            from catavs.runtime.introspect import live_services

            deadline = time.monotonic() + 60
            while not any(r["name"] == "recorder" for r in live_services(router.port, listen_s=0.2)):
                assert time.monotonic() < deadline and rec.poll() is None, rec.stderr.read() if rec.poll() else ""
            sent = replay(data, router.port, rate=0, topics=["catavs/pioneer/tracker/sites"])
            _, err = rec.communicate(timeout=120)  # --duration ends it
        finally:
            if rec.poll() is None:
                rec.kill()
                rec.wait()
    assert rec.returncode == 0, err
    files = sorted(tmp_path.glob("catavs-*-*.mcap"))
    assert len(files) >= 2, (files, err)  # split at ~0.2 MB (whole chunks of 1 MB, ~0.13 MB compressed)
    assert all(str(f) in err for f in files)  # the paths written are printed
    got = sum(1 for f in files for m in read_run(f) if m.topic == "catavs/pioneer/tracker/sites")
    assert got == sent.total
