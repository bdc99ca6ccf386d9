"""``catavs bench faults``'s fault-free latency runs: the deployment they start runs the example's
scenario at the asked frame rate for the asked driver time, and checks clean (no network needed)."""

import pytest

from catavs.bench.faults import bench_faults, latency_manifest
from catavs.deploy.example import example_manifest, write_manifest
from catavs.deploy.manifest import check_manifest, load_manifest, load_scenario_of, service_params
from catavs.errors import CatavsError
from catavs.scenario import load_scenario
from catavs.services import REGISTRY


@pytest.mark.parametrize("fps, seconds, steps", [(60.0, 8.0, 480), (25.0, 8.0, 200), (200.0, 0.004, 2)])
def test_the_latency_run_is_the_example_at_the_asked_rate(tmp_path, fps, seconds, steps):
    m = latency_manifest(tmp_path / "lat", tls=True, seconds=seconds, fps=fps)
    mf, base = load_manifest(write_manifest(tmp_path / "lat", m))
    assert check_manifest(mf, base, REGISTRY) == []
    sc, original = load_scenario_of(mf), load_scenario(example_manifest()["params"]["scenario"])
    assert sc.control.dt_s == pytest.approx(1.0 / fps)
    # only the control period differs from the example's scenario
    drop = {"name": None, "control": None}
    assert {**sc.model_dump(), **drop} == {**original.model_dump(), **drop}
    assert {**sc.control.model_dump(), "dt_s": None} == {**original.control.model_dump(), "dt_s": None}
    robot = next(e for e in mf.hosts["robot"].services if e.service == "simulator")
    assert service_params(mf, "robot", robot)["max_steps"] == steps
    assert mf.link.tls is True


def test_the_plain_tcp_latency_run_turns_tls_off(tmp_path):
    m = latency_manifest(tmp_path, tls=False, seconds=1.0, fps=60.0)
    assert m["link"]["tls"] is False


@pytest.mark.parametrize("kw", [{"latency_fps": 0.0}, {"latency_fps": -5.0}, {"latency_s": 0.0}])
def test_a_rate_or_duration_that_is_not_positive_is_refused_before_anything_starts(kw):
    with pytest.raises(CatavsError, match="must be > 0"):
        bench_faults(**kw)
