"""The study's ``planned`` model on draws that start with a modelled normal more than 90 degrees
from the measured one (issue #14's antipodal flaw, 44 of the 2000 default draws, seed 0)."""

from __future__ import annotations

import numpy as np
import pytest

import catavs.study as study
from catavs.geometry import pose_error
from catavs.planning import lines_in_camera
from catavs.scenario import load_scenario

#: Of the 44 draws (2000 draws, seed 0) whose measured normal starts past 90 degrees from the
#: model's: four that the chord blend (the reference flipped to the model's side, starting
#: antipodal to the measurement) loses and the geodesic blend converges (measured: 24 of the 44
#: converged before, 39 after).
ANTIPODAL = [17, 140, 169, 281]


@pytest.fixture(scope="module")
def draws():
    sc = load_scenario("arm-eye-in-hand")
    return sc, study._sample(sc, 2000, np.random.default_rng(0), 2.0, 0.2, 20.0, 0.2, 0.3)


def _run(sc, d, idx, steps):
    out = study.simulate_runs(sc, d["T_initial"][idx], d["K_hat"][idx], d["u_hat"][idx], d["h_hat"][idx], steps,
                              None, "sphere", "planned")
    te, re = pose_error(out["T_final"], np.broadcast_to(np.eye(4), out["T_final"].shape))
    conv = ((out["lost_reason"] == 0) & (te < study.CONVERGED_TRANSLATION_M) & (re < study.CONVERGED_ROTATION_DEG)
            & (out["final_feature_error"] < study.CONVERGED_FEATURE_ERROR))
    return out, conv


def test_the_draws_start_past_90_degrees_and_the_reference_starts_at_the_measurement(draws, monkeypatch):
    sc, d = draws
    idx = np.array(ANTIPODAL)
    seen = {}
    make = study._make_plan

    def spy(T0, u_m, m_m, n_measured, *a, **kw):
        n_model, _, _ = lines_in_camera(np.array(T0), u_m, m_m)
        seen["dot"] = np.einsum("rki,rki->rk", n_measured, n_model)
        return make(T0, u_m, m_m, n_measured, *a, **kw)

    monkeypatch.setattr(study, "_make_plan", spy)
    out, _ = _run(sc, d, idx, 1)
    assert np.all(np.min(seen["dot"], axis=1) < 0)  # some line's model normal past 90 degrees
    np.testing.assert_array_less(out["initial_feature_error"], 1e-12)  # was 2.0 (the antipodal chord)


def test_geodesic_blend_converges_where_the_chord_blend_lost(draws, monkeypatch):
    sc, d = draws
    idx = np.array(ANTIPODAL)
    out, conv = _run(sc, d, idx, 1500)
    assert conv.all(), out["lost_reason"]
    make = study._make_plan
    monkeypatch.setattr(study, "_make_plan", lambda *a, geodesic=False: make(*a, geodesic=False))
    old, old_conv = _run(sc, d, idx, 1500)
    np.testing.assert_allclose(old["initial_feature_error"], 2.0, atol=1e-9)
    assert not old_conv.any()
