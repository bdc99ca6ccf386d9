"""Issue #14, a miscalibrated camera with h estimated: ``StateDepthEstimator.sigma_flow`` (the
scenario's ``control.calibration_sigma``) models the lifted normals' motion as off eq. (12)'s flow
by a fraction of it, so steps dominated by rotation (whose image through a wrong calibration leaks
into the translation's signature) no longer overwrite the estimate, and the NIS is consistent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from catavs.depth import StateDepthEstimator
from catavs.errors import ScenarioError
from catavs.geometry import se3_exp
from catavs.scenario import load_scenario
from tests.test_depth_consistency import WRONG, _unit
from tests.test_depth_state import _lines
from tests.test_feature_sets import _trajectory

ROOT = Path(__file__).resolve().parent.parent


def _two_phases(read, sigma_flow: float):
    """60 steps of translation, then 300 of rotation with little translation (as
    tests/test_depth_consistency.py), q = 0, exact normals read through ``read`` (None: the true
    calibration): h relative error (k,) after each phase, and the mean NIS."""
    lines = _lines(7)
    tw1 = np.array([0.1, -0.08, 0.1, 0.0, 0.0, 0.0])
    tw2 = np.array([0.004, 0.003, -0.004, 0.15, -0.1, 0.12])
    ns1, hs1, us1 = _trajectory(lines, tw1, 0.04, 60)
    T1 = np.eye(4)
    for _ in range(60):
        T1 = T1 @ se3_exp(0.04 * tw1)
    ns2, hs2, us2 = _trajectory(lines.transformed(np.linalg.inv(T1)), tw2, 0.04, 300)
    f = (lambda n: n) if read is None else (lambda n: _unit(n @ read.T))
    est = StateDepthEstimator(1.5 * hs1[0], sigma_n=1e-6, q=0.0, sigma_flow=sigma_flow)
    for t in range(60):
        est.step(f(ns1[t]), f(ns1[t + 1]), us1[t], tw1, 0.04)
    e1 = est.h_hat / hs1[-1] - 1
    for t in range(300):
        est.step(f(ns2[t]), f(ns2[t + 1]), us2[t], tw2, 0.04)
    return e1, est.h_hat / hs2[-1] - 1, est.mean_nis()


def test_a_calibration_sigma_keeps_rotation_steps_from_overwriting_h_and_the_nis_consistent():
    """Through a 12 % wrong calibration, without sigma_flow the rotation phase drags h by more
    than 14 % on some line and the mean NIS is ~1e8 (the model far too confident); with sigma_flow
    = 0.1 the rotation phase moves h by less than 2.5 % on every line and the median NIS is within
    [0.5, 10] (chi-square(2) would be 2)."""
    a1, a2, nis0 = _two_phases(WRONG, 0.0)
    b1, b2, nis1 = _two_phases(WRONG, 0.1)
    assert np.abs(a2 - a1).max() > 0.14 and np.median(nis0) > 1e6
    assert np.abs(b2 - b1).max() < 0.025, b2 - b1
    assert 0.5 < np.median(nis1) < 10, nis1


def test_with_a_true_calibration_sigma_flow_costs_little():
    """Exact normals, the true calibration: sigma_flow = 0.1 down-weights every step by its flow,
    so the guess (+50 %) is forgotten a little less (h to 1e-3 instead of 1e-5), never more wrong."""
    e1, e2, _ = _two_phases(None, 0.0)
    f1, f2, _ = _two_phases(None, 0.1)
    assert np.abs(e2).max() < 1e-5
    assert np.abs(f2).max() < 1e-3


def _scenario(tmp_path: Path, **control):
    data = yaml.safe_load((ROOT / "catavs/scenarios/arm-eye-to-hand-miscalibrated.yaml").read_text())
    data["control"] = {**data["control"], **control}
    path = tmp_path / "sc.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_scenario(str(path))


def test_the_scenario_field_defaults_to_zero_reaches_the_filter_and_refuses_bad_values(tmp_path):
    from catavs.pipeline.arm import ArmController, arm_task, camera_from_base
    from catavs.pipeline.streams import model_rng

    assert load_scenario("arm-eye-to-hand-miscalibrated").control.calibration_sigma == 0.0
    for bad in (-0.1, 1.0):
        with pytest.raises(ScenarioError, match="calibration_sigma"):
            _scenario(tmp_path, calibration_sigma=bad)
    sc = _scenario(tmp_path, interaction="estimated", calibration_sigma=0.1)
    task = arm_task(sc)
    lines = task.lines_o.transformed(task.T_c_o_star).canonical()
    ctrl = ArmController(task, lines.n[:, :2] / lines.n[:, 2:], camera_from_base(task), model_rng(0), "exact")
    T0 = np.linalg.inv(task.T_w_c0) @ task.T_w_o0
    l0 = task.lines_o.transformed(T0).canonical()
    ctrl.step(0, l0.n[:, :2] / l0.n[:, 2:], np.ones(len(l0), bool), T0)
    assert ctrl.depth.sigma_flow == 0.1
