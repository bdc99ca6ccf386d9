"""Closing the loop through images (issue 3's acceptance): every built-in scenario converges with
``--features image``, tracking every line (or mark) through the whole run without loss; and on
rendered images the great-circle fit handles short arcs and hyperbolic images where the general
conic fit and ``cv2.fitEllipse`` fail."""

from __future__ import annotations

import pytest

from catavs.image.evaluate import evaluate
from catavs.runner import simulate
from catavs.scenario import builtin_names, load_scenario

_SLOW = {"pioneer-hyper", "pioneer-para"}  # long runs; in `make test-all` (CI) with the reference summaries


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in _SLOW else n
                                  for n in builtin_names()])
def test_every_builtin_scenario_converges_through_images(name):
    s = simulate(load_scenario(name), "image").summary()
    assert s["converged"], s["status"]
    assert s["tracking_losses"] == 0
    if s["kind"] == "arm":
        assert s["final_translation_error_m"] < 0.02
        assert s["final_rotation_error_deg"] < 2.0


@pytest.mark.parametrize("xi", [1.0, 0.8])
def test_great_circle_fit_beats_conic_fits_on_short_arcs(xi):
    rows = evaluate(xis=(xi,), arcs_deg=(60.0, 90.0, 120.0), noise_sigmas=(8.0,), trials=8, seed=1)
    for r in rows:
        assert r["great_circle_failed"] <= 1, r
        assert r["great_circle_rms"] < 0.01, r
        # the acceptance target is at most half; on these arcs it is far better
        assert r["great_circle_rms"] <= 0.5 * r["conic_rms"], r
        if r["arc_deg"] <= 90.0:
            assert r["conic_rms"] > 10 * r["great_circle_rms"], r
            assert r["canny_fitellipse_rms"] is None or r["canny_fitellipse_rms"] > 10 * r["great_circle_rms"], r
