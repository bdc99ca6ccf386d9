"""The CLI: bad input gets one line and exit code 2; sim --json prints the documented object."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from catavs.scenario import builtin_names, load_scenario

CATAVS = [sys.executable, "-m", "catavs.cli.main"]


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*CATAVS, *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def _assert_one_line_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0]


def _write(tmp_path: Path, doc: dict, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


def _base_doc() -> dict:
    return load_scenario("arm-eye-in-hand").model_dump(mode="json")


def test_scenarios_lists_every_builtin_one_line_each():
    proc = run("scenarios")
    assert proc.returncode == 0
    lines = proc.stdout.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == builtin_names()
    assert len(builtin_names()) == 6


def test_unknown_scenario(tmp_path):
    _assert_one_line_error(run("sim", "no-such-scenario"), "unknown scenario")


def test_malformed_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("kind: arm\nlines: [1, 2\n")
    _assert_one_line_error(run("sim", str(p)), "not valid YAML")


def test_missing_file(tmp_path):
    _assert_one_line_error(run("sim", str(tmp_path / "none.yaml")), "no such scenario file")


def test_bad_field_is_named(tmp_path):
    doc = _base_doc()
    doc["control"]["gain"]["value"] = -1.0
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "control.gain.value")


def test_negative_h_is_named(tmp_path):
    doc = _base_doc()
    doc["lines"][0]["h_m"] = -1.0
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "lines.0.h_m")


def test_pioneer_nonpositive_h(tmp_path):
    doc = load_scenario("pioneer-para").model_dump(mode="json")
    doc["line_height_m"] = 0.0
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "line_height_m")


def test_line_through_mirror_centre(tmp_path):
    doc = _base_doc()
    doc["lines"][0] = {"point_m": [0.0, 0.0, 0.0], "u": [1.0, 0.0, 0.0]}
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "mirror centre")


def test_fewer_than_three_independent_lines(tmp_path):
    doc = _base_doc()
    doc["lines"] = [doc["lines"][1]] * 3  # the same interpretation plane three times
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "rank")


def test_two_lines_rejected(tmp_path):
    doc = _base_doc()
    doc["lines"] = doc["lines"][:2]
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "lines")


def test_unknown_field_rejected(tmp_path):
    doc = _base_doc()
    doc["colour"] = "red"
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "colour")


@pytest.mark.parametrize("name", ["arm-eye-in-hand", "pioneer-experiment"])
def test_sim_json_and_outputs(tmp_path, name):
    out = tmp_path / "run.mcap"
    proc = run("sim", name, "--features", "exact", "--json", "--out", str(out), "--report", str(tmp_path / "rep"))
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    for key in ("scenario", "converged", "iterations", "final_feature_error"):
        assert key in obj
    if name.startswith("arm"):
        assert {"final_translation_error_m", "final_rotation_error_deg"} <= obj.keys()
    else:
        assert {"final_lateral_error_m", "final_angular_error_rad", "settling_distance_m"} <= obj.keys()
    assert obj["converged"] is True
    assert out.is_file() and out.stat().st_size > 1000
    assert obj["report"] and all(Path(p).is_file() for p in obj["report"])


def test_negative_seed(tmp_path):
    _assert_one_line_error(run("sim", "arm-eye-in-hand", "--seed", "-1"), "seed")


def test_negative_seed_in_file(tmp_path):
    doc = _base_doc()
    doc["seed"] = -5
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "seed")


def test_non_utf8_file(tmp_path):
    p = tmp_path / "bin.yaml"
    p.write_bytes(b"\xff\xfe\x00kind: arm")
    _assert_one_line_error(run("sim", str(p)), "not a text file")


def test_directory_as_scenario(tmp_path):
    _assert_one_line_error(run("sim", str(tmp_path)), "is a directory")


def test_unwritable_report_dir(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    _assert_one_line_error(run("sim", "pioneer-experiment", "--features", "exact", "--report", str(f)), "--report")


def test_study_non_finite_setting():
    _assert_one_line_error(run("study", "convergence", "arm-eye-in-hand", "--samples", "4", "--max-scale", "nan"),
                           "finite")


def test_inconsistent_camera(tmp_path):
    doc = _base_doc()
    doc["camera"]["xi"] = 0.3  # a parabolic mirror has xi = 1
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "xi")


def test_both_noise_settings(tmp_path):
    doc = _base_doc()
    doc["features"]["noise_amplitude_px"] = 1.0
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "not both")


def test_huge_step_limit(tmp_path):
    doc = _base_doc()
    doc["control"]["max_steps"] = 10**11
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "max_steps")


def test_zero_normal(tmp_path):
    doc = _base_doc()
    doc["lines"][0]["n"] = [0.0, 0.0, 0.0]
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "lines.0")


def test_pioneer_stage_thresholds_named(tmp_path):
    doc = load_scenario("pioneer-para").model_dump(mode="json")
    doc["control"]["theta_resume_rad"] = 2.0
    _assert_one_line_error(run("sim", str(_write(tmp_path, doc))), "control")


def test_bag_info_and_missing_file(tmp_path):
    out = tmp_path / "run.mcap"
    assert run("sim", "pioneer-experiment", "--features", "exact", "--json", "--out", str(out)).returncode == 0
    proc = run("bag", "info", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["finished"] is True and info["messages"] > 1000
    topics = info["topics"]
    assert topics["catavs/pioneer/controller/features"]["count"] == topics["catavs/pioneer/sim/command"]["count"]
    _assert_one_line_error(run("bag", "info", str(tmp_path / "none.mcap")), "not found")


def test_usage_error_is_one_line():
    _assert_one_line_error(run("sim", "arm-eye-in-hand", "--features", "telepathy"), "--features")
