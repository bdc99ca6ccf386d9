"""The study's ``planned`` model (catavs.study, catavs.planning): a reference s*(t) along a planned
pose path with a feedforward term."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from catavs.errors import CatavsError
from catavs.geometry import pose_error
from catavs.scenario import load_scenario
from catavs.study import (
    CONVERGED_FEATURE_ERROR,
    CONVERGED_ROTATION_DEG,
    CONVERGED_TRANSLATION_M,
    _sample,
    run_convergence_study,
    simulate_runs,
)

#: Draws of the study's default distribution (300 draws, seed 0) that the ``hybrid`` model loses
#: and ``planned`` converges (measured with the defaults of catavs.planning: 32 such draws of
#: 300, 5 the other way round; the ones below all start behind a line). 27 and 73 were in this
#: list before the sphere set's geodesic start blend (catavs.planning.start_rotation); with it
#: they diverge (the 300-draw total is unchanged, 287: other draws converge instead).
WINS = [26, 28, 77, 80]


def _converged(out: dict) -> np.ndarray:
    T = out["T_final"]
    te, re = pose_error(T, np.broadcast_to(np.eye(4), T.shape))
    return ((out["lost_reason"] == 0) & (te < CONVERGED_TRANSLATION_M) & (re < CONVERGED_ROTATION_DEG)
            & (out["final_feature_error"] < CONVERGED_FEATURE_ERROR))


@pytest.fixture(scope="module")
def draws():
    sc = load_scenario("arm-eye-in-hand")
    d = _sample(sc, 300, np.random.default_rng(0), 2.0, 0.2, 20.0, 0.2, 0.3)
    return sc, d


def _run(sc, d, idx, interaction, steps=1500):
    return simulate_runs(sc, d["T_initial"][idx], d["K_hat"][idx], d["u_hat"][idx], d["h_hat"][idx], steps,
                         None, "sphere", interaction)


def test_planned_converges_on_draws_the_hybrid_model_loses(draws):
    sc, d = draws
    idx = np.array(WINS)
    hyb = _run(sc, d, idx, "hybrid")
    plan = _run(sc, d, idx, "planned")
    assert not _converged(hyb).any()
    assert _converged(plan).all()
    assert not (plan["lost_reason"] == 1).any()
    assert np.all(plan["path_clearance_m"] > 0)
    sc_behind = load_scenario("arm-eye-in-hand")
    from catavs.study import starts_behind_line

    assert starts_behind_line(sc_behind, d["T_initial"][idx]).all()


def test_zero_length_path_stays_at_the_goal(draws):
    """Degenerate branch: the camera starts at the goal, the path has zero length (D = 0): the
    reference is s* from the first step, the error 0 (to rounding), the camera does not move."""
    sc, d = draws
    R = 6
    I = np.broadcast_to(np.eye(4), (R, 4, 4)).copy()
    out = simulate_runs(sc, I, d["K_hat"][:R], d["u_hat"][:R], d["h_hat"][:R], 50, None, "sphere", "planned")
    # (the first measurement equals s* to rounding: the study's s* is fitted from the canonical
    # normals, the measurement from the moment in the camera frame)
    np.testing.assert_allclose(out["T_final"], I, atol=1e-14)
    assert np.all(out["final_feature_error"] < 1e-14)
    assert (out["lost_reason"] == 0).all()


@pytest.mark.parametrize("feature_set", ["sphere", "paper"])
def test_planned_small_displacements_converge_and_report_the_clearance(feature_set):
    sc = load_scenario("arm-eye-in-hand")
    r = run_convergence_study(sc, 12, 3, max_scale=0.3, steps=1000, feature_set=feature_set, interaction="planned")
    assert r.converged.all()
    s = r.summary()
    assert s["model"] == "planned" and s["feature_set"] == feature_set
    assert (s["plan_speed_fraction"], s["plan_feedback_gain_factor"], s["plan_detour_margin_m"]) == (0.8, 0.5, 0.0)
    assert s["median_planned_path_clearance_m"] > 0 and 0 <= s["planned_path_near_line_fraction"] <= 1
    assert r.path_clearance_m.shape == (12,)


def test_planned_is_not_the_invariant_sets():
    sc = load_scenario("arm-eye-in-hand")
    with pytest.raises(CatavsError, match="planned"):
        run_convergence_study(sc, 2, 0, steps=5, feature_set="invariant", interaction="planned")
    r = subprocess.run([sys.executable, "-m", "catavs.cli.main", "study", "convergence", "arm-eye-in-hand",
                        "--samples", "2", "--steps", "5", "--feature-set", "invariant", "--interaction", "planned"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "planned" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_planned_converges_90_percent_of_the_300_default_draws():
    """The 300 default draws (seed 0, 1500 steps): planned converges >= 90 % and more of the runs
    that start behind a line than hybrid, none lost to degeneracy (measured: 287 of 300, 71 of 80
    behind a line; hybrid 260, 47 of 80; docs/features.md has the 2000-draw figures)."""
    sc = load_scenario("arm-eye-in-hand")
    hyb = run_convergence_study(sc, 300, 0, steps=1500, feature_set="sphere", interaction="hybrid", workers=2)
    plan = run_convergence_study(sc, 300, 0, steps=1500, feature_set="sphere", interaction="planned", workers=2)
    behind = plan.starts_behind_line
    assert plan.converged.mean() >= 0.9
    assert plan.converged[behind].sum() > hyb.converged[behind].sum()
    assert not np.isin(plan.lost_reason, (1, 3, 4, 5, 7)).any()
