"""The distributed pipeline (one process per service, over Zenoh on 127.0.0.1) against the same
stages in one process; the recorder loses nothing; only loopback TCP is used; launch files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from distributed_runs import assert_same_run, run_services
from sockets import sockets as _sockets

from catavs.errors import CatavsError
from catavs.recording.runs import result_from_recording
from catavs.runtime.launch import LAUNCH_DIR, builtin_launch_text, load_launch
from catavs.scenario import builtin_names, load_scenario
from catavs.services import REGISTRY

ROOT = Path(__file__).resolve().parent.parent


def _distributed(tmp_path: Path, scenario: str, audit: dict | None = None):
    from catavs.scenario import ArmScenario

    robot = "arm" if isinstance(load_scenario(scenario), ArmScenario) else "pioneer"

    def during(lx, step):
        if audit is not None and step == 3 and not audit:
            for p in lx.procs:
                audit[p.entry.name] = _sockets(p.popen.pid)
            audit["router"] = _sockets(lx.router.process.pid)

    run, rec = run_services(tmp_path, scenario, robot, during=during, timeout_s=600)
    return run, result_from_recording(rec)


@pytest.mark.parametrize("scenario", [pytest.param("arm-eye-in-hand", marks=pytest.mark.slow), "arm-eye-to-hand"])
def test_distributed_arm_equals_in_process(tmp_path, scenario):
    from catavs.runner import simulate

    audit: dict = {}
    run, dist = _distributed(tmp_path, scenario, audit)
    assert run.end is not None and run.end.converged, run.end
    # the same stages in one process (catavs sim --features image): the same run, step for step
    ref = simulate(load_scenario(scenario), "image")
    assert_same_run(dist, ref)
    d, r = dist.summary(), ref.summary()
    for key in ("converged", "tracking_losses", "interaction_rank"):
        assert d[key] == r[key], key
    assert abs(d["final_translation_error_m"] - r["final_translation_error_m"]) < 1e-7
    # the recorder lost nothing: every data topic published was recorded, message for message
    published, recorded = run.published(), run.recorded()
    data = {t: n for t, n in published.items() if t.startswith("catavs/") and "/@" not in t}
    assert data and all(recorded.get(t) == n for t, n in data.items()), (data, recorded)
    # sockets of every process: TCP on 127.0.0.1 only, no UDP
    assert set(audit) >= {"camera", "tracker", "features", "simulator", "recorder", "router"}
    for name, (addrs, udp) in audit.items():
        assert udp == 0, name
        assert addrs and addrs <= {"127.0.0.1", "0.0.0.0"}, (name, addrs)


@pytest.mark.slow
def test_distributed_pioneer_matches_in_process(tmp_path):
    """A shortened pioneer-para (2 m of line) through the services, against the same in process."""
    from catavs.runner import simulate

    data = yaml.safe_load((ROOT / "catavs/scenarios/pioneer-para.yaml").read_text())
    data.update(name="pioneer-short", distance_m=2.0)
    path = tmp_path / "pioneer-short.yaml"
    path.write_text(yaml.safe_dump(data))
    run, dist = _distributed(tmp_path, str(path))
    assert run.end is not None and run.end.status.startswith("covered"), run.end
    ref = simulate(load_scenario(str(path)), "image")
    assert dist.s.shape == ref.s.shape
    np.testing.assert_allclose(dist.state, ref.state, rtol=0, atol=1e-9)
    assert dist.summary()["converged"] == ref.summary()["converged"]


def test_shipped_launch_files_are_in_sync_and_load():
    names = builtin_names()
    assert sorted(p.stem for p in LAUNCH_DIR.glob("*.yaml")) == sorted(names)
    for name in names:
        path = LAUNCH_DIR / f"{name}.yaml"
        assert path.read_text() == builtin_launch_text(name), "run python -m catavs.runtime.launch"
        launch = load_launch(path, REGISTRY)
        sim = next(s for s in launch.services if s.service == "simulator")
        assert set(launch.params_of(sim)["wait_for"]) == {s.name for s in launch.services} - {"simulator"}


@pytest.mark.parametrize("text, message", [
    ("services: []\nname: x\n", "services: List should have at least 1 item"),
    ("name: x\nservices:\n  - {name: a, service: teleporter}\n", "services.0.service"),
    ("name: x\nservices:\n  - {name: a, service: camera}\n  - {name: a, service: tracker}\n", "repeated: a"),
    ("name: x\nservices:\n  - {name: a, service: camera, params: {fps: -1}}\n", "parameter fps"),
    ("name: x\nservices:\n  - {name: a, service: camera, params: {colour: red}}\n", "parameter colour"),
    ("name: x\nservices:\n  - {name: 'a b', service: camera}\n", "not a plain key"),
    ("name: [unclosed\n", "not valid YAML"),
])
def test_bad_launch_files_are_one_line_errors(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CatavsError, match=message.replace("[", r"\[").replace(".", r"\.")):
        load_launch(path, REGISTRY)
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "up", str(path)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("catavs: error: launch file"), proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_service_parameters_are_one_line_errors():
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "service", "camera", "--set", "format=tiff"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "parameter format" in proc.stderr and proc.stderr.count("\n") == 1
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "service", "teleporter"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown service 'teleporter'" in proc.stderr


def test_feature_stage_lost_and_empty_lines_are_invalid_not_nan_crashes():
    """Degenerate input of the feature stage: a lost line, a line with no site, one with 3 sites."""
    from catavs.pipeline.estimate import FeatureStage
    from catavs.pipeline.tracking import LineTracks

    sc = load_scenario("arm-eye-in-hand")
    from catavs.scenario import cameras

    cam = cameras(sc)[1]
    n_true = np.array([0.3, -0.2, 0.93])
    n_true /= np.linalg.norm(n_true)
    a = np.cross(n_true, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n_true, a)
    psi = np.linspace(-0.6, 0.6, 40)
    X = np.cos(psi)[:, None] * a + np.sin(psi)[:, None] * b
    X = np.where(X[:, 2:] < 0, -X, X)
    uv, seen = cam.project(X)
    good = uv[seen]
    tracks = LineTracks([good, np.zeros((0, 2)), good[:3], good], np.array([n_true, n_true, n_true, [np.nan] * 3]),
                        np.array([True, True, True, False]), np.array(["tracked", "tracked", "tracked", "lost"]))
    est = FeatureStage(cam).estimate(tracks)
    assert est.valid.tolist() == [True, False, False, False]
    np.testing.assert_allclose(est.s[0], n_true[:2] / n_true[2], atol=1e-9)
    assert np.isnan(est.s[1:]).all()
