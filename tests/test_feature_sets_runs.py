"""Closed-loop runs with the new feature set and the online depth estimate, the study's feature
sets side by side and its crossing detection, and the CLI's one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from catavs.runner.arm import simulate_arm
from catavs.runner.pioneer import simulate_pioneer
from catavs.scenario import load_scenario
from catavs.study import run_convergence_study


def _arm(name: str, **control):
    sc = load_scenario(name)
    return sc.model_copy(update={"control": sc.control.model_copy(update=control),
                                 "robot": sc.robot.model_copy(update={"kind": "free-flyer"})})


def test_default_feature_set_and_interaction_are_the_papers():
    sc = load_scenario("arm-eye-in-hand")
    assert sc.control.features == "paper" and sc.control.interaction == "desired"


@pytest.mark.parametrize("name", ["arm-eye-in-hand", "arm-eye-to-hand"])
def test_sphere_features_converge_exact(name):
    res = simulate_arm(_arm(name, features="sphere"), "exact")
    assert res.converged, res.status
    assert res.s.shape[1] == 3 * len(res.lines_target)
    assert res.translation_error_m[-1] < 1e-4 and res.rotation_error_deg[-1] < 1e-2
    # the sign of n is continuous: a flip would move some component of a unit n by at least
    # 2 / sqrt(3) = 1.15 in one step; a step's motion moves it by at most
    # dt (|w|max + |v|max / h) ~ 0.04 (1 + 0.5 / h), ~0.05 here
    jumps = np.abs(np.diff(res.s, axis=0)).max()
    assert jumps < 0.5


def test_sphere_features_converge_sampled():
    res = simulate_arm(_arm("arm-eye-in-hand", features="sphere"), "sampled")
    assert res.converged, res.status
    assert res.translation_error_m[-1] < 0.05  # measured 33 mm: see docs/features.md


@pytest.mark.parametrize("guess", [0.5, 1.5])
def test_estimated_depths_converge_and_match_known_h(guess):
    sc = load_scenario("arm-eye-in-hand")
    # the same model at the current pose with the true h (the estimate is what differs)
    known = simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(update={"interaction": "current"})}),
                         "exact")
    sc = sc.model_copy(update={"control": sc.control.model_copy(update={"interaction": "estimated",
                                                                         "h_guess_factor": guess})})
    res = simulate_arm(sc, "exact")
    assert res.converged, res.status
    assert res.translation_error_m[-1] <= 2 * known.translation_error_m[-1]
    assert res.rotation_error_deg[-1] <= 2 * known.rotation_error_deg[-1]
    sm = res.summary()
    assert np.allclose(np.array(sm["h_hat_initial_m"]) / np.array(sm["h_true_initial_m"]), guess)
    assert np.abs(sm["final_h_relative_error"]).max() < 0.05
    assert res.h_hat.shape == res.h_sigma.shape == (res.t_s.size, 4)


def test_pioneer_metric_target_with_online_h_has_no_bias():
    sc = load_scenario("pioneer-experiment")  # h_hat = 1.5 m, true 1.2 m: -20 cm without estimation
    sc = sc.model_copy(update={"control": sc.control.model_copy(update={"h_estimation": "online"})})
    res = simulate_pioneer(sc, "sampled")
    sm = res.summary()
    assert res.converged, res.status
    assert abs(sm["final_lateral_error_m"]) <= 0.01
    assert abs(sm["final_h_relative_error"]) < 0.05


def test_study_sphere_versus_paper_same_draws():
    sc = load_scenario("arm-eye-in-hand")
    a = run_convergence_study(sc, 24, 11, steps=400, feature_set="paper")
    b = run_convergence_study(sc, 24, 11, steps=400, feature_set="sphere")
    assert np.array_equal(a.T_initial, b.T_initial)
    assert b.s_star.shape == (24, 12)
    sa, sb = a.summary(), b.summary()
    assert sb["lost_fraction"]["degenerate"] == 0.0
    assert sa["starts_across_fraction"] == sb["starts_across_fraction"]
    assert set(sa["lost_fraction"]) == {"degenerate", "out_of_view", "joint_limit", "diverged"}
    assert sb["converged_fraction"] >= sa["converged_fraction"]


def test_study_counts_jumps_over_nz_zero():
    """Runs that step straight over n_z = 0 (no step lands within |n_z| < 1e-3) are lost with
    their own reason (5), not left among the unfinished; the sphere set has none."""
    sc = load_scenario("arm-eye-in-hand")
    a = run_convergence_study(sc, 64, 2, steps=300, feature_set="paper")
    assert np.count_nonzero(a.lost_reason == 5) > 0
    assert a.summary()["lost_fraction"]["degenerate"] >= np.count_nonzero(a.lost_reason == 5) / 64
    b = run_convergence_study(sc, 64, 2, steps=300, feature_set="sphere")
    assert not np.isin(b.lost_reason, (1, 3, 5)).any()


def test_cli_study_feature_sets_json_and_errors(tmp_path):
    import subprocess
    import sys

    def run(*args):
        return subprocess.run([sys.executable, "-m", "catavs.cli.main", *args], capture_output=True, text=True,
                              timeout=600)

    r = run("study", "convergence", "arm-eye-in-hand", "--samples", "6", "--steps", "20",
            "--feature-set", "paper,sphere", "--json", "--plot", str(tmp_path / "s.png"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc["feature_sets"]) == {"paper", "sphere"} and doc["seed"] == 0
    for fs in ("paper", "sphere"):
        sm = doc["feature_sets"][fs]["summary"]
        for key in ("converged_fraction", "lost_fraction", "local_minimum_fraction", "unfinished_fraction",
                    "starts_across_fraction", "seed"):
            assert key in sm
    assert (tmp_path / "s.png").stat().st_size > 0
    for args, needle in ((["--feature-set", "plucker"], "plucker"), (["--interaction", "estimated"], "desired")):
        r = run("study", "convergence", "arm-eye-in-hand", *args)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_pioneer_controller_service_estimates_and_publishes_h(tmp_path):
    """The controller-pioneer service with h_estimation online: it publishes catavs.DepthEstimate
    each servo step, and its estimate follows the in-process run's, fed the same features."""
    from catavs.depth import depth_topic
    from catavs.scenario import scenario_to_json
    from catavs.schemas import DepthEstimateMessage, FeatureEstimate, PioneerCommandMessage, Timestamp
    from catavs.services.controller import ControllerParams, PioneerControllerService

    sc = load_scenario("pioneer-experiment")
    sc = sc.model_copy(update={"control": sc.control.model_copy(update={"h_estimation": "online"}),
                               "distance_m": 2.0})
    res = simulate_pioneer(sc, "sampled")
    path = tmp_path / "p.json"
    path.write_text(scenario_to_json(sc))
    c = PioneerControllerService(ControllerParams(scenario=str(path), s_star="scenario"))
    assert depth_topic("pioneer") in c.outputs
    hs, omegas = [], []
    for i, s in enumerate(res.s):
        out = c.handle("", FeatureEstimate(timestamp=Timestamp.from_ns(i), step=i, phase="run", s=list(s),
                                           valid=[True]))
        (d,) = [m for _, m in out if isinstance(m, DepthEstimateMessage)]
        hs.append(d.h_hat_m[0])
        omegas.append([m for _, m in out if isinstance(m, PioneerCommandMessage)][0].omega)
    assert np.allclose(hs, res.h_hat, rtol=1e-9, atol=0)
    assert np.allclose(omegas, res.omega_cmd, rtol=1e-9, atol=1e-12)
    assert abs(hs[-1] / sc.line_height_m - 1) < 0.05


def test_distributed_arm_controller_accepts_the_sphere_set(tmp_path):
    """(It refused it while the features message carried s only; see test_distributed_feature_sets.)"""
    from catavs.scenario import scenario_to_json
    from catavs.services.controller import ArmControllerService, ControllerParams

    path = tmp_path / "sc.json"
    path.write_text(scenario_to_json(_arm("arm-eye-in-hand", features="sphere")))
    c = ArmControllerService(ControllerParams(scenario=str(path), s_star="scenario"))
    c.build(c.predicted_s_star())
    assert c.controller.sphere and c.s_star.shape == (12,)
