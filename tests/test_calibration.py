"""Calibration files and checkerboard calibration (catavs.calibration, ``catavs camera ...``).

Round trip: checkerboards rendered through a known distorted camera -> ``catavs camera calibrate``
(cv2.omnidir) -> ``catavs camera import`` -> the scenario camera block: xi within 2 %, generalised
focal lengths within 0.5 %, centre within 1 px. Fixtures written by hand in each published format
(tests/data/calibration/) import to their numbers; bad files and other models are one line, exit 2.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from catavs.calibration import OmniCalibration, read_calibration, read_kalibr, write_kalibr, write_opencv
from catavs.calibration.calibrate import board_poses, render_checkerboard
from catavs.camera import CentralCamera
from catavs.scenario import CameraSpec, load_scenario, parse_scenario

DATA = Path(__file__).parent / "data" / "calibration"
CATAVS = [sys.executable, "-m", "catavs.cli.main"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*CATAVS, *args], capture_output=True, text=True, timeout=600)


def one_line_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0], lines[0]


# ------------------------------------------------------------------------------------ round trip
#  name: (xi, gamma_u, gamma_v, u0, v0, k1, k2, p1, p2, W, H, fov_deg), boards: (n, max angle deg,
#  distance m, pattern, square m)
TRUE_CAMERAS = {
    "parabolic": ((1.0, 190.0, 189.0, 322.0, 238.0, -0.04, 0.004, 4e-4, -3e-4, 640, 480, 115.0),
                  (16, 105.0, 0.18, (9, 7), 0.03)),
    "hyperbolic": ((0.8, 230.0, 232.0, 318.0, 244.0, -0.12, 0.02, -6e-4, 5e-4, 640, 480, 105.0),
                   (12, 85.0, 0.2, (8, 6), 0.04)),
}


def true_camera(params) -> CentralCamera:
    xi, gu, gv, u0, v0, k1, k2, p1, p2, W, H, fov = params
    return CentralCamera.from_generalized_focal(xi, gu, gv, u0, v0, W, H, fov, k1=k1, k2=k2, p1=p1, p2=p2)


def calibrate_through_cli(tmp_path: Path, camera: CentralCamera, boards) -> tuple[dict, str]:
    """Render the boards, ``camera calibrate`` them, ``camera import`` the result: (block, stdout)."""
    n, angle, distance, pattern, square = boards
    rng = np.random.default_rng(1)
    paths = []
    for i, T in enumerate(board_poses(n, pattern, square, distance, angle, rng)):
        p = tmp_path / f"board{i:02d}.png"
        cv2.imwrite(str(p), render_checkerboard(camera, pattern, square, T, supersample=2))
        paths.append(str(p))
    out = tmp_path / "omni.yaml"
    cal = run("camera", "calibrate", *paths, "--pattern", f"{pattern[0]}x{pattern[1]}", "--square-m", str(square),
              "-o", str(out))
    assert cal.returncode == 0, cal.stderr
    assert out.is_file() and (tmp_path / "omni-camchain.yaml").is_file()
    imp = run("camera", "import", str(out), "-o", str(tmp_path / "camera.yaml"))
    assert imp.returncode == 0, imp.stderr
    return yaml.safe_load((tmp_path / "camera.yaml").read_text())["camera"], cal.stdout


@pytest.mark.parametrize("name", list(TRUE_CAMERAS))
def test_calibration_round_trip(tmp_path, name):
    params, boards = TRUE_CAMERAS[name]
    xi, gu, gv, u0, v0, k1 = params[:6]
    block, stdout = calibrate_through_cli(tmp_path, true_camera(params), boards)
    rms = float(re.search(r"reprojection error \(rms\): ([0-9.]+) px", stdout).group(1))
    print(f"{name}: {stdout}")
    assert 0 < rms < 0.3
    assert block["mirror"] == "unified"
    assert abs(block["xi"] / xi - 1) < 0.02
    assert abs(block["gamma_u_px"] / gu - 1) < 0.005 and abs(block["gamma_v_px"] / gv - 1) < 0.005
    assert abs(block["u0_px"] - u0) < 1.0 and abs(block["v0_px"] - v0) < 1.0
    assert np.sign(block["k1"]) == np.sign(k1)
    # the Kalibr camchain written beside it says the same
    kal = read_kalibr(tmp_path / "omni-camchain.yaml")
    assert kal.xi == pytest.approx(block["xi"]) and kal.fx_px == pytest.approx(block["gamma_u_px"])
    # and the block is a scenario camera
    cam = CameraSpec(**block).build()
    assert cam.has_distortion and cam.xi == pytest.approx(block["xi"])


# ------------------------------------------------------------------------------------ fixtures
def test_opencv_yaml_fixture_as_the_omnidir_sample_writes_it():
    """No image size in the sample's file: the caller gives it; xi a plain number; skew kept."""
    cal = read_calibration(DATA / "opencv_omnidir.yaml", 640, 480)
    assert (cal.xi, cal.fx_px, cal.fy_px, cal.cx_px, cal.cy_px) == (0.8, 230.51, 231.97, 318.22, 244.05)
    assert cal.skew_px == 0.15
    assert (cal.k1, cal.k2, cal.p1, cal.p2) == (-0.12, 0.02, -6e-4, 5e-4)
    assert (cal.width_px, cal.height_px) == (640, 480) and cal.rms_px == pytest.approx(0.0935)


def test_opencv_xml_fixture_with_matrix_xi_and_image_size():
    cal = read_calibration(DATA / "opencv_omnidir.xml")
    assert (cal.xi, cal.fx_px, cal.fy_px, cal.cx_px, cal.cy_px) == (1.0036, 190.12, 189.75, 401.5, 298.3)
    assert cal.skew_px == 0
    assert (cal.k1, cal.k2, cal.p1, cal.p2) == (-0.04, 0.004, 4e-4, -3e-4)
    assert (cal.width_px, cal.height_px) == (800, 600)


def test_kalibr_camchain_fixture_first_camera():
    cal = read_calibration(DATA / "kalibr_camchain.yaml")
    assert (cal.xi, cal.fx_px, cal.fy_px, cal.cx_px, cal.cy_px) == (0.80065662, 833.006, 830.345, 373.850, 253.749)
    assert (cal.k1, cal.k2, cal.p1, cal.p2) == (-0.33518750, 0.13211436, 0.00055967, 0.00057686)
    assert (cal.width_px, cal.height_px) == (752, 480)
    none = read_calibration(DATA / "kalibr_omni_none.yaml")
    assert (none.xi, none.k1, none.k2, none.p1, none.p2) == (1.0, 0, 0, 0, 0)
    with pytest.raises(Exception, match="camera_model 'pinhole' is not supported"):
        read_kalibr(DATA / "kalibr_camchain.yaml", camera="cam1")


def test_imported_camera_projects_as_opencv_does():
    """The scenario camera built from an imported file gives OpenCV's own pixels (its frame y down)."""
    cal = read_calibration(DATA / "opencv_omnidir.yaml", 640, 480)
    cam = CameraSpec(**cal.camera_block()).build()
    rng = np.random.default_rng(0)
    X = rng.normal(size=(500, 3))
    X[:, 2] = np.abs(X[:, 2]) + 0.5
    K = np.array([[cal.fx_px, cal.skew_px, cal.cx_px], [0, cal.fy_px, cal.cy_px], [0, 0, 1]])
    theirs, _ = cv2.omnidir.projectPoints((X * [1, -1, 1]).reshape(1, -1, 3), np.zeros(3), np.zeros(3), K, cal.xi,
                                          np.array([[cal.k1, cal.k2, cal.p1, cal.p2]]))
    ours, vis = cam.project(X)
    assert vis.all() and np.abs(theirs.reshape(-1, 2) - ours).max() < 1e-8


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_write_then_read_both_formats(tmp_path, suffix):
    cal = OmniCalibration(0.93, 201.5, 199.25, 321.5, 240.25, 0.0, -0.05, 0.006, 3e-4, -2e-4, 640, 480, 0.12)
    back = read_calibration(write_opencv(tmp_path / f"c{suffix}", cal))
    kal = read_calibration(write_kalibr(tmp_path / "chain.yaml", cal))
    for got in (back, kal):
        for f in ("xi", "fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "width_px", "height_px"):
            assert getattr(got, f) == pytest.approx(getattr(cal, f), rel=1e-12), f


def test_import_cli_prints_the_block():
    proc = run("camera", "import", str(DATA / "kalibr_camchain.yaml"))
    assert proc.returncode == 0, proc.stderr
    block = yaml.safe_load(proc.stdout)["camera"]
    assert block["xi"] == 0.80065662 and block["k1"] == -0.33518750 and block["width_px"] == 752


@pytest.mark.parametrize("name, needle", [
    ("kalibr_pinhole.yaml", "camera_model 'pinhole' is not supported"),
    ("kalibr_omni_equidistant.yaml", "distortion_model 'equidistant' is not supported"),
    ("opencv_no_xi.yaml", "no xi"),
    ("opencv_five_coefficients.xml", "must hold 4 coefficients"),
    ("opencv_omnidir.yaml", "give --width and --height"),
    ("broken.yaml", "not valid YAML"),
    ("truncated.xml", "not a readable OpenCV FileStorage file"),
    ("missing.yaml", "no such file"),
])
def test_bad_files_are_one_line_exit_2(name, needle):
    one_line_error(run("camera", "import", str(DATA / name)), needle)


def test_calibrate_cli_errors(tmp_path):
    one_line_error(run("camera", "calibrate", str(tmp_path / "none.png"), "--pattern", "9x7", "--square-m", "0.03"),
                   "not an image OpenCV can read")
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((48, 64), 128, np.uint8))
    one_line_error(run("camera", "calibrate", str(blank), "--pattern", "9by7", "--square-m", "0.03"), "COLSxROWS")
    one_line_error(run("camera", "calibrate", str(blank), "--pattern", "9x7", "--square-m", "0.03",
                       "-o", str(tmp_path / "x.yaml")), "at least 3 are needed")


# ------------------------------------------------------------------------------------ closing the loop
ARM_TRUE = (1.0, 200.0, 200.0, 512.0, 384.0, -0.05, 0.004, 3e-4, -2e-4, 1024, 768, 125.0)


@pytest.mark.slow
def test_arm_eye_in_hand_converges_through_images_with_an_imported_distorted_calibration(tmp_path):
    """The built-in arm-eye-in-hand scenario, its camera given lens distortion (k1 != 0), the
    controller and tracker using the calibration imported from `camera calibrate` of that camera."""
    from catavs.runner import simulate

    est, stdout = calibrate_through_cli(tmp_path, true_camera(ARM_TRUE), (16, 90.0, 0.18, (9, 7), 0.03))
    print(stdout)
    doc = load_scenario("arm-eye-in-hand").model_dump(mode="json", exclude_none=True)
    xi, gu, gv, u0, v0, k1, k2, p1, p2 = ARM_TRUE[:9]
    doc["camera"].update(k1=k1, k2=k2, p1=p1, p2=p2)
    doc["camera_estimate"] = {k: est[k] for k in ("xi", "gamma_u_px", "gamma_v_px", "u0_px", "v0_px", "skew_px",
                                                   "k1", "k2", "p1", "p2")}
    scenario = parse_scenario(doc)
    assert scenario.camera.build().has_distortion and est["k1"] != 0
    summary = simulate(scenario, "image").summary()
    print(summary)
    assert summary["converged"], summary
