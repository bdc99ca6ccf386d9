"""The feature stage: edge sites or dots to s = (B3, B4) per line (eq. 6), with covariance and
validity, through the ESTIMATED camera.

Lines: a least-squares (or robust, ``feature_fit``) great-circle fit of each line's inlier sites
lifted to the sphere (:func:`catavs.image.me_conic.fit_spheres`, Sampson pixel residuals; compiled,
:mod:`catavs.image.me_conic_jit`, unless ``MEConfig(kernels="numpy")``),
warm-started from the tracker's curve; s from the fitted normal, cov_s (2, 2) from the fit.
Dots: n = X1 x X2 of each pair of lifted dots (:func:`catavs.image.dots.features_from_dot_pairs`),
no covariance (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.camera import CentralCamera
from catavs.features import features_from_normal
from catavs.image import me_conic, me_conic_jit
from catavs.image.dots import features_from_dot_pairs, normal_from_dots
from catavs.image.fit import MIN_INLIERS
from catavs.image.me import MEConfig

from .tracking import DotTracks, LineTracks

__all__ = ["FeatureEstimate", "FeatureStage"]


@dataclass(frozen=True, eq=False)
class FeatureEstimate:
    """s (k, 2) (NaN where not valid), cov_s (k, 2, 2) (NaN where unknown), valid (k,),
    n_sites (k,) the sites or dots each estimate used; n (k, 3) the fitted unit normals and
    n_valid (k,) where they are defined (n_z = 0 included: the ``sphere`` feature set's input,
    :mod:`catavs.feature_sets`), None when not computed."""

    s: np.ndarray
    cov_s: np.ndarray
    valid: np.ndarray
    n_sites: np.ndarray
    n: np.ndarray | None = None
    n_valid: np.ndarray | None = None


class FeatureStage:
    """:class:`LineTracks` or :class:`DotTracks` to :class:`FeatureEstimate`; ``pairs`` (the
    dots defining each line) for dots."""

    def __init__(self, camera_est: CentralCamera, me_config: MEConfig | None = None,
                 pairs: list[tuple[int, int]] | None = None) -> None:
        self.camera, self.me_config, self.pairs = camera_est, me_config or MEConfig(), pairs

    def estimate(self, tracks: LineTracks | DotTracks) -> FeatureEstimate:
        if isinstance(tracks, DotTracks):
            return self.from_dots(tracks)
        return self.from_lines(tracks)

    def from_lines(self, tracks: LineTracks) -> FeatureEstimate:
        k = len(tracks.sites)
        counts = np.array([len(p) for p in tracks.sites], dtype=int)
        m = max(int(counts.max(initial=0)), 1)
        P, mask = np.zeros((k, m, 2)), np.zeros((k, m), bool)
        for i, p in enumerate(tracks.sites):
            P[i, : len(p)], mask[i, : len(p)] = p, True
        P[~mask] = self.camera.K[:2, 2]  # padding: lifted, then masked out
        # lines the tracker lost, or with too few sites to fit, are not fitted: invalid, s NaN
        fit = np.flatnonzero(np.asarray(tracks.valid, bool) & np.isfinite(tracks.n).all(axis=1)
                             & (counts >= MIN_INLIERS))
        n, cov, ok = np.full((k, 3), np.nan), np.full((k, 2, 2), np.nan), np.zeros(k, bool)
        if fit.size:
            cfg = self.me_config
            fit_spheres = me_conic_jit.fit_spheres if cfg.kernels == "compiled" else me_conic.fit_spheres
            n[fit], cov[fit], ok[fit] = fit_spheres(self.camera, P[fit], mask[fit], tracks.n[fit],
                                                    np.zeros(fit.size, bool), cfg.feature_iter,
                                                    cfg.feature_fit == "robust")
        n = np.where(ok[:, None], np.where(n[:, 2:] < 0, -n, n), [0.0, 0.0, 1.0])
        n_ok = ok.copy()
        s, nondeg = features_from_normal(n)
        ok &= nondeg
        return FeatureEstimate(np.where(ok[:, None], s, np.nan), np.where(ok[:, None, None], cov, np.nan),
                               ok, np.where(ok, counts, 0), np.where(n_ok[:, None], n, np.nan), n_ok)

    def from_dots(self, tracks: DotTracks) -> FeatureEstimate:
        if self.pairs is None:
            raise ValueError("dots need the pairs that define the lines")
        centres = np.where(np.asarray(tracks.found, bool)[:, None], tracks.centres, np.nan)
        s, valid = features_from_dot_pairs(centres, self.pairs, self.camera)
        used = np.array([2 * int(tracks.found[i] and tracks.found[j]) for i, j in self.pairs])
        n = np.array([normal_from_dots(centres[i], centres[j], self.camera) for i, j in self.pairs]).reshape(-1, 3)
        n_ok = np.isfinite(n).all(axis=1)
        return FeatureEstimate(s, np.full((len(self.pairs), 2, 2), np.nan), valid, used, n, n_ok)
