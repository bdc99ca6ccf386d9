"""The study's ``hybrid`` model of the sphere set (:func:`catavs.study.hybrid_rows`): per line the
mean model within 90 degrees of the goal's normal, the current model past it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from catavs.errors import CatavsError
from catavs.feature_sets import sphere_error
from catavs.scenario import load_scenario
from catavs.study import hybrid_rows, run_convergence_study


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_hybrid_rows_pick_the_model_per_line():
    rng = np.random.default_rng(3)
    R, k = 200, 4
    n_star = _unit(rng.normal(size=(R, k, 3)))
    n = _unit(rng.normal(size=(R, k, 3)))
    L_cur, L_mean = rng.normal(size=(R, 3 * k, 6)), rng.normal(size=(R, 3 * k, 6))
    L, e = hybrid_rows(n, n_star, L_cur, L_mean)
    past = np.einsum("rki,rki->rk", n, n_star) < 0
    assert past.any() and (~past).any()
    for r in range(R):
        for i in range(k):
            rows = slice(3 * i, 3 * i + 3)
            if past[r, i]:
                np.testing.assert_array_equal(L[r, rows], L_cur[r, rows])
                np.testing.assert_allclose(e[r, rows], -sphere_error(n_star[r, i], n[r, i]), atol=1e-15)
                # tangent at the current normal, where L_cur lives: n . e = 0
                assert abs(n[r, i] @ e[r, rows]) < 1e-12
            else:
                np.testing.assert_array_equal(L[r, rows], L_mean[r, rows])
                np.testing.assert_array_equal(e[r, rows], n[r, i] - n_star[r, i])


def test_hybrid_rows_degenerate_branches():
    n_star = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])
    n = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]])  # exactly 90 degrees; antipodal
    L_cur, L_mean = np.ones((1, 6, 6)), np.zeros((1, 6, 6))
    L, e = hybrid_rows(n, n_star, L_cur, L_mean)
    np.testing.assert_array_equal(L[0, :3], 0.0)  # n . n* = 0: within (the mean model)
    np.testing.assert_array_equal(e[0, :3], n[0, 0] - n_star[0, 0])
    np.testing.assert_array_equal(L[0, 3:], 1.0)  # n = -n*: past, the chord -2 n*
    np.testing.assert_allclose(e[0, 3:], -2.0 * n_star[0, 1], atol=1e-15)


def test_hybrid_equals_mean_when_no_line_passes_90_degrees():
    """Small displacements (no normal ever 90 degrees from the goal's): hybrid is the mean model."""
    sc = load_scenario("arm-eye-in-hand")
    a = run_convergence_study(sc, 16, 5, max_scale=0.2, steps=800, feature_set="sphere", interaction="mean")
    b = run_convergence_study(sc, 16, 5, max_scale=0.2, steps=800, feature_set="sphere", interaction="hybrid")
    assert a.converged.all()
    np.testing.assert_array_equal(a.T_final, b.T_final)


@pytest.mark.slow
def test_hybrid_converges_more_runs_that_start_behind_a_line():
    """The same 300 default draws (seed 0): hybrid converges more of the runs that start behind a
    line than the mean model, and no fewer of the others, none lost to degeneracy (measured: 47
    and 213 against 36 and 213; on 80 or 150 draws the difference is within the noise, so the
    test takes 300; docs/features.md has the 2000-draw figures)."""
    sc = load_scenario("arm-eye-in-hand")
    mean = run_convergence_study(sc, 300, 0, steps=1500, feature_set="sphere", interaction="mean", workers=2)
    hyb = run_convergence_study(sc, 300, 0, steps=1500, feature_set="sphere", interaction="hybrid", workers=2)
    behind = hyb.starts_behind_line
    assert behind.any()
    assert hyb.converged[behind].sum() > mean.converged[behind].sum()
    assert hyb.converged[~behind].sum() >= mean.converged[~behind].sum()
    assert not (hyb.lost_reason == 1).any()


def test_hybrid_is_the_sphere_sets_only():
    sc = load_scenario("arm-eye-in-hand")
    with pytest.raises(CatavsError, match="hybrid"):
        run_convergence_study(sc, 2, 0, steps=5, feature_set="paper", interaction="hybrid")
    r = subprocess.run([sys.executable, "-m", "catavs.cli.main", "study", "convergence", "arm-eye-in-hand",
                        "--samples", "2", "--steps", "5", "--feature-set", "paper,sphere", "--interaction", "hybrid"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "hybrid" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
