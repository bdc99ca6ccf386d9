"""Tests for catavs.image.fit: the robust great-circle fit on the sphere vs the paper's conic route."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.camera import CentralCamera
from catavs.conics import sample_line_image
from catavs.estimation import features_from_points_sphere
from catavs.features import features_from_normal
from catavs.image.fit import (
    estimate_features,
    fit_conic_route,
    fit_great_circle_robust,
    lift_jacobian,
)
from catavs.lines import ConicKind, PluckerLine, line_image_kind

SEED = 1618

CAMERAS = {
    "parabolic": CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 320.0, 240.0, 640, 480),
    "hyperbolic": CentralCamera.from_generalized_focal(0.8, 200.0, 200.0, 320.0, 240.0),
    "elliptical": CentralCamera.from_generalized_focal(0.5, 250.0, 250.0, 320.0, 240.0),
    "perspective": CentralCamera.from_generalized_focal(0.0, 400.0, 400.0, 320.0, 240.0),
}
PARA = CAMERAS["parabolic"]


def _random_line(rng: np.random.Generator) -> PluckerLine:
    P = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(1.0, 2.0)])
    u = rng.normal(size=3)
    u[2] *= 0.3
    return PluckerLine.from_point_direction(P, u)


def _arc(cam: CentralCamera, n: np.ndarray, width_rad: float, rng: np.random.Generator, m: int = 30,
         centre_rad: float = 0.5):
    """m sites (px) and unit image normals on an arc of the great circle n.X = 0 of angular width
    width_rad, centred within +-centre_rad of the circle's highest point; None if not all seen."""
    ez = np.array([0.0, 0.0, 1.0])
    p = ez - (ez @ n) * n
    p /= np.linalg.norm(p)
    u = np.cross(n, p)

    def at(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return cam.project(np.cos(phi)[:, None] * p + np.sin(phi)[:, None] * u)

    for _ in range(50):
        phi = rng.uniform(-centre_rad, centre_rad) + np.linspace(-width_rad / 2, width_rad / 2, m)
        uv, vis = at(phi)
        if (vis & cam.in_image(uv)).all():
            t = at(phi + 1e-6)[0] - at(phi - 1e-6)[0]
            nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
            return uv, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    return None


def _random_plane(rng: np.random.Generator, lo: float = 0.0, hi: float = 1.5) -> np.ndarray:
    """A unit normal with |s| in [lo, hi] (s = (n_x, n_y) / n_z), n_z > 0."""
    r, a = rng.uniform(lo, hi), rng.uniform(0, 2 * np.pi)
    n = np.array([r * np.cos(a), r * np.sin(a), 1.0])
    return n / np.linalg.norm(n)


def _trials(cam, width_deg, n_trials, rng, noise_px=1.0, lo=0.0, hi=1.5, outliers=0.0):
    """Feature errors (n_trials, 2) of the robust sphere fit, plain sphere LSQ and the conic route."""
    eg, el, ec = [], [], []
    while len(eg) < n_trials:
        n = _random_plane(rng, lo, hi)
        arc = _arc(cam, n, np.radians(width_deg), rng)
        if arc is None:
            continue
        uv, nrm = arc
        pts = uv + rng.uniform(-noise_px, noise_px, len(uv))[:, None] * nrm
        if outliers:
            bad = rng.permutation(len(uv))[: int(round(outliers * len(uv)))]
            pts[bad] += 20.0 * rng.choice([-1.0, 1.0], bad.size)[:, None] * nrm[bad]
        s_true = features_from_normal(n)[0]
        eg.append(fit_great_circle_robust(pts, cam).s - s_true)
        el.append(features_from_points_sphere(pts, cam)[0] - s_true)
        ec.append(fit_conic_route(pts, cam).s - s_true)
    return np.array(eg), np.array(el), np.array(ec)


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def test_lift_jacobian_matches_finite_differences():
    cam = CAMERAS["hyperbolic"]
    uv = np.array([[100.0, 50.0], [400.0, 300.0], [320.0, 240.0]])
    h = 1e-5
    fd = np.stack([(cam.lift(uv + d)[0] - cam.lift(uv - d)[0]) / (2 * h) for d in ([h, 0], [0, h])], -1)
    np.testing.assert_allclose(lift_jacobian(uv, cam), fd, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_exact_points_recover_features(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED)
    done = 0
    while done < 10:
        line = _random_line(rng)
        pts, _ = sample_line_image(line, cam, step_px=8.0)
        if pts.shape[0] < 10:
            continue
        s_true = features_from_normal(line.n)[0]
        fit = estimate_features(pts, cam, method="sphere")
        assert fit.valid and fit.n_inliers == pts.shape[0]
        assert np.abs(fit.s - s_true).max() <= 1e-9 * (1.0 + np.abs(s_true).max())
        assert fit.rms_px < 1e-8
        assert fit.n[2] >= 0 and np.all(np.abs(fit.cov_s) < 1e-12)
        done += 1


@pytest.mark.parametrize("width_deg", [60, 90, 120])
def test_great_circle_beats_conic_route_on_arcs(width_deg):
    """Acceptance target: at 1 px uniform noise along the normal, parabolic camera, 200 trials,
    RMS |s error| of the sphere fit <= half the conic route's (asserted at every arc width)."""
    rng = np.random.default_rng(SEED + width_deg)
    eg, el, ec = _trials(PARA, width_deg, 200, rng)
    ratio = _rms(eg) / _rms(ec)
    assert ratio <= 0.5, f"{width_deg} deg: sphere {_rms(eg):.4g}, conic {_rms(ec):.4g}, ratio {ratio:.3g}"
    # the robust fit loses little against plain least squares on clean (outlier-free) data
    assert _rms(eg) <= 1.25 * _rms(el)
    assert _rms(eg) < 0.02


@pytest.mark.parametrize("name", ["hyperbolic", "elliptical"])
def test_great_circle_beats_conic_route_other_mirrors(name):
    rng = np.random.default_rng(SEED)
    eg, _, ec = _trials(CAMERAS[name], 90, 100, rng)
    assert _rms(eg) <= 0.5 * _rms(ec) and _rms(eg) < 0.02


@pytest.mark.slow
def test_perspective_routes_agree():
    """xi = 0: the conic route is a straight-line (double line) fit, itself a 2-parameter fit."""
    rng = np.random.default_rng(SEED)
    eg, _, ec = _trials(CAMERAS["perspective"], 40, 100, rng)
    assert _rms(eg) < 0.01 and _rms(ec) < 0.01
    assert 0.5 < _rms(eg) / _rms(ec) < 2.0


def test_outliers_rejected_by_robust_fit():
    """20 % of the sites moved 20 px along the normal, 90-degree arcs, 1 px noise."""
    clean_g, _, _ = _trials(PARA, 90, 60, np.random.default_rng(SEED))
    eg, el, ec = _trials(PARA, 90, 60, np.random.default_rng(SEED), outliers=0.2)
    assert _rms(eg) <= 1.5 * _rms(clean_g) + 1e-3
    assert _rms(el) >= 5.0 * _rms(eg)  # plain least squares on the sphere is pulled
    assert _rms(ec) >= 5.0 * _rms(eg)


def test_robust_conic_route_rejects_outliers():
    """The robust conic route on long (150-degree) arcs with 20 % outliers: much better than plain
    in the median (its RMS stays dominated by the conic fit's own instability)."""
    rng = np.random.default_rng(SEED)
    plain, robust = [], []
    while len(plain) < 30:
        n = _random_plane(rng, 0.0, 1.0)
        arc = _arc(PARA, n, np.radians(150), rng, centre_rad=0.0)
        if arc is None:
            continue
        uv, nrm = arc
        pts = uv + rng.uniform(-1, 1, len(uv))[:, None] * nrm
        bad = rng.permutation(len(uv))[:6]
        pts[bad] += 20.0 * nrm[bad]
        s_true = features_from_normal(n)[0]
        plain.append(fit_conic_route(pts, PARA).s - s_true)
        robust.append(fit_conic_route(pts, PARA, robust=True).s - s_true)
    med_plain, med_robust = (np.median(np.linalg.norm(e, axis=1)) for e in (plain, robust))
    assert med_robust < 0.1 * med_plain, (med_robust, med_plain)


def test_outlier_weights_and_inlier_mask():
    rng = np.random.default_rng(SEED)
    n = _random_plane(rng, 0.5, 1.0)
    uv, nrm = _arc(PARA, n, np.radians(90), rng)
    pts = uv + rng.uniform(-1, 1, len(uv))[:, None] * nrm
    bad = np.arange(0, len(uv), 5)
    pts[bad] += 20.0 * nrm[bad]
    fit = fit_great_circle_robust(pts, PARA)
    assert fit.valid
    assert not fit.inliers[bad].any() and np.all(fit.weights[bad] == 0)
    assert fit.n_inliers == len(uv) - bad.size
    assert fit.rms_px < 1.0


@pytest.mark.parametrize("sigma_known", [False, True])
def test_covariance_is_consistent(sigma_known):
    rng = np.random.default_rng(SEED)
    n = np.array([0.3, -0.5, 1.0])
    n /= np.linalg.norm(n)
    s_true = features_from_normal(n)[0]
    uv, nrm = _arc(PARA, n, np.radians(90), rng)
    err, covs, maha = [], [], []
    for _ in range(500):
        pts = uv + rng.uniform(-1, 1, len(uv))[:, None] * nrm
        fit = fit_great_circle_robust(pts, PARA, sigma_px=1 / np.sqrt(3) if sigma_known else None)
        d = fit.s - s_true
        err.append(d)
        covs.append(fit.cov_s)
        maha.append(d @ np.linalg.solve(fit.cov_s, d))
    C_emp = np.cov(np.array(err).T)
    C_pred = np.mean(covs, axis=0)
    ratios = np.linalg.eigvals(np.linalg.solve(C_pred, C_emp)).real
    assert np.all(ratios > 1 / 1.5) and np.all(ratios < 1.5), ratios
    # E[d^2] = 2 for a known covariance; ~2.15 with sigma estimated from 28 dof (Hotelling)
    assert 1.7 < np.mean(maha) < 2.6


def test_conic_route_covariance_is_consistent_on_long_arcs():
    """with_cov: the propagated covariance matches the scatter where the fit is near-linear
    (150-degree arcs, 0.1 px); it is NaN unless asked for."""
    rng = np.random.default_rng(SEED)
    n = np.array([0.3, -0.5, 1.0])
    n /= np.linalg.norm(n)
    uv, nrm = _arc(PARA, n, np.radians(150), rng, centre_rad=0.0)
    err, covs = [], []
    for _ in range(200):
        fit = fit_conic_route(uv + rng.uniform(-0.1, 0.1, len(uv))[:, None] * nrm, PARA, with_cov=True)
        assert fit.valid
        err.append(fit.s - features_from_normal(n)[0])
        covs.append(fit.cov_s)
    ratios = np.linalg.eigvals(np.linalg.solve(np.mean(covs, axis=0), np.cov(np.array(err).T))).real
    assert np.all(ratios > 1 / 1.5) and np.all(ratios < 1.5), ratios
    assert np.isnan(fit_conic_route(uv, PARA).cov_s).all()


def test_hyperbolic_images_and_short_arcs():
    """Hyperbolic images (xi = 0.8, |s| in [2, 3]) on 30-degree arcs, 1 px: the sphere fit stays
    accurate; the conic route's error is of order 1 (reported in the assertion message)."""
    cam = CAMERAS["hyperbolic"]
    rng = np.random.default_rng(SEED)
    n = _random_plane(rng, 2.0, 3.0)
    assert line_image_kind(n, cam.xi) is ConicKind.HYPERBOLA
    eg, _, ec = _trials(cam, 30, 100, rng, lo=2.0, hi=3.0)
    msg = f"sphere {_rms(eg):.4g} conic {_rms(ec):.4g}"
    assert _rms(eg) < 0.1, msg
    assert _rms(ec) > 5.0 * _rms(eg), msg


def test_degenerate_branch_is_not_valid():
    # a vertical line: its interpretation plane contains the mirror axis (n_z = 0)
    line = PluckerLine.from_point_direction(np.array([1.0, 0.3, 0.5]), np.array([0.0, 0.0, 1.0]))
    assert abs(line.n[2]) < 1e-15
    for cam in (PARA, CAMERAS["hyperbolic"]):
        pts, _ = sample_line_image(line, cam, step_px=5.0)
        assert pts.shape[0] >= 10
        fit = fit_great_circle_robust(pts, cam)
        assert not fit.valid and np.isnan(fit.s).all()
        cfit = fit_conic_route(pts, cam)
        assert not cfit.valid and np.isnan(cfit.s).all()


def test_too_few_or_bad_points_are_not_valid():
    rng = np.random.default_rng(SEED)
    uv, _ = _arc(PARA, _random_plane(rng), np.radians(90), rng)
    for pts in (uv[:3], uv[:0], np.full((10, 2), np.nan), np.repeat(uv[:1], 10, axis=0)):
        for method in ("sphere", "conic"):
            fit = estimate_features(pts, PARA, method=method)
            if method == "sphere" or pts.shape[0] < 5 or not np.isfinite(pts).all():
                assert not fit.valid, (method, pts.shape)
    with pytest.raises(ValueError):
        estimate_features(uv, PARA, method="ellipse")
