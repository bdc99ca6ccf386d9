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
    m = latency_manifest(tmp_path / "lat", {}, seconds=seconds, fps=fps)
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
    m = latency_manifest(tmp_path, {"link": "tcp"}, seconds=1.0, fps=60.0)
    assert m["link"]["tls"] is False


@pytest.mark.parametrize("kw", [{"latency_fps": 0.0}, {"latency_fps": -5.0}, {"latency_s": 0.0}])
def test_a_rate_or_duration_that_is_not_positive_is_refused_before_anything_starts(kw):
    with pytest.raises(CatavsError, match="must be > 0"):
        bench_faults(**kw)


def test_a_variant_changes_the_links_images_and_composes_the_base(tmp_path):
    from catavs.bench.faults import COMPOSED_GROUP, parse_variant
    from catavs.deploy.host import plan_host
    from catavs.deploy.zenoh_configs import acl

    v = parse_variant("format=raw, scale=0.5,compose=yes")
    assert v == {"format": "raw", "scale": 0.5, "compose": "yes"}
    m = latency_manifest(tmp_path / "lat", v, seconds=1.0, fps=60.0)
    assert m["link"]["tls"] is True and m["link"]["images"]["format"] == "raw" and m["link"]["images"]["scale"] == 0.5
    mf, base = load_manifest(write_manifest(tmp_path / "lat", m))
    assert check_manifest(mf, base, REGISTRY) == []
    groups = {e.name: e.process for e in mf.hosts["base"].services}
    assert groups == {"tracker": COMPOSED_GROUP, "features": COMPOSED_GROUP, "controller-arm": COMPOSED_GROUP,
                      "recorder": None}
    camera = next(e for e in mf.hosts["robot"].services if e.service == "camera")
    assert {k: service_params(mf, "robot", camera)[k] for k in ("format", "scale")} == {"format": "raw", "scale": 0.5}
    plan = plan_host(mf, base, "base", tmp_path / "run", REGISTRY)
    # one session for the group: its members share its client config, and it logs in as the group
    assert set(plan.clients) == {COMPOSED_GROUP, "recorder", "supervisor-base"}
    files = plan.service_client_files()
    assert files["tracker"] == files["features"] == files["controller-arm"] == plan.client_files()[COMPOSED_GROUP]
    assert files["recorder"] != files["tracker"]
    assert {s.name: s.process for s in plan.launch.services}["features"] == COMPOSED_GROUP
    # the group's session may put what each member publishes, and nothing else
    from catavs.deploy.manifest import placement

    pl = placement(mf, REGISTRY)
    rules = {r["id"]: r for r in acl(mf, "base", pl)["rules"]}
    put = set(rules[f"put-{COMPOSED_GROUP}"]["key_exprs"])
    for name in ("tracker", "features", "controller-arm"):
        assert set(pl.publishes[name]) <= put
        assert f"catavs/@control/status/{name}" in put and f"catavs/@live/{name}" in put
    assert not set(pl.publishes.get("recorder", [])) - set(rules["put-recorder"]["key_exprs"])
    assert "put-tracker" not in rules


def test_compose_no_and_the_default_run_each_service_apart(tmp_path):
    from catavs.bench.faults import parse_variant

    for v in (parse_variant("compose=no"), {}):
        m = latency_manifest(tmp_path / "lat", v, seconds=1.0, fps=60.0)
        assert all("process" not in e for h in m["hosts"].values() for e in h["services"])


@pytest.mark.parametrize("spec, message", [
    ("format=gif", "format"), ("scale=0", "scale"), ("scale=1.5", "scale"), ("quality=0", "jpeg_quality"),
    ("link=udp", "link is tls or tcp"), ("compose=maybe", "compose is yes or no"), ("speed=2", "not key=value"),
    ("format", "not key=value"), ("scale=0.5,scale=0.25", "given twice")])
def test_a_bad_variant_is_a_one_line_error(spec, message):
    from catavs.bench.faults import parse_variant

    with pytest.raises(CatavsError, match=message) as err:
        parse_variant(spec)
    assert "\n" not in str(err.value)


def test_a_bad_variant_is_refused_before_anything_starts():
    with pytest.raises(CatavsError, match="not key=value"):
        bench_faults(latency_only=True, variants=["nonsense"])


def test_the_cli_says_a_bad_variant_in_one_line():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "catavs.cli", "bench", "faults", "--latency-only", "--variant",
                        "scale=2"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--variant 'scale=2': scale" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
