"""Online estimation of each line's distance h from the motion of its interpretation-plane normal.

Beyond the paper: the interaction matrices (eqs. (12), (15)) need each line's h, which a user
rarely knows. For a line with unit normal n and direction u (a consistent Plücker pair,
``h n = P x u``) seen by a camera with body twist ``(v, w)`` (the camera frame, ViSP order):

* eq. (12): ``n_dot = rho (v . n) (u x n) - w x n`` with ``rho = 1 / h``: linear in rho;
* the distance itself moves: ``m = h n`` obeys ``m_dot = -v x u - w x m``, so
  ``h_dot = n . m_dot = -v . (u x n)`` and ``rho_dot = rho^2 v . (u x n)``.

:class:`DepthEstimator` is an extended Kalman filter on rho, one scalar state per line (the lines
are independent): between two measurements the state is propagated with ``rho_dot`` over the
step (two half steps, Jacobian ``1 + 2 rho v . (u x n) dt/2``), and each new normal gives the
3-vector measurement ``z = (n_1 - n_0) / dt + w x n_m = rho phi + noise`` with
``phi = (v . n_m)(u x n_m)``, n_m the normalised midpoint of the two normals (second-order
accurate). The measurement noise is ``2 sigma_n^2 / dt^2`` per component (two normals, each with
per-component noise sigma_n); the update is the scalar information form
``P+ = 1 / (1/P + |phi|^2 / r)``, ``rho+ = rho + P+ phi . (z - rho phi) / r``.

Observability: rho is seen only while the camera translates along the plane's normal
(``v . n != 0``, ``|phi|`` > 0): a pure rotation or a translation inside the interpretation plane
leaves n's motion independent of h. Then the filter only propagates (its variance grows by the
process noise ``q``); :meth:`DepthEstimator.information` reports the accumulated ``sum |phi|^2 / r``
per line, to say where the motion excited the estimate. This is the filter form of the active
structure-from-motion observers for lines (e.g. Mateus, Tahri & Miraldo, IROS 2018), reduced to the
single unknown that the interaction matrix needs once u is modelled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from catavs.errors import ShapeError
from catavs.geometry import pose_inverse, skew, so3_exp, so3_log

#: rho is kept within these multiples of its initial value (a guard against a wild update before
#: the filter has seen any motion; far outside any +-50 % initial error).
RHO_CLAMP = (0.05, 20.0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def depth_measurement(n0: np.ndarray, n1: np.ndarray, u: np.ndarray, twist_vw: np.ndarray,
                      dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The linear measurement ``z = rho phi`` (eq. (12)) of k lines between two normals.

    Parameters: n0, n1 (k, 3) unit normals at the start and end of a step (oriented alike); u
    (k, 3) directions consistent with them; twist_vw (6,) the camera's body twist (m/s, rad/s)
    held over the step; dt_s > 0. Returns (z (k, 3) in 1/s, phi (k, 3) in m/s).
    """
    n0, n1, u = (np.asarray(a, dtype=float) for a in (n0, n1, u))
    tw = np.asarray(twist_vw, dtype=float)
    if n0.shape != n1.shape or n0.shape != u.shape or n0.shape[-1:] != (3,) or tw.shape != (6,):
        raise ShapeError(f"n0 {n0.shape}, n1 {n1.shape}, u {u.shape}: expected (k, 3); twist {tw.shape}: (6,)")
    v, w = tw[:3], tw[3:]
    nm = _unit(n0 + n1)
    um = _unit(u - np.sum(u * nm, axis=-1, keepdims=True) * nm)
    z = (n1 - n0) / dt_s + np.cross(w, nm)
    phi = (nm @ v)[:, None] * np.cross(um, nm)
    return z, phi


def executed_body_twist(T_c_o_0: np.ndarray, T_c_o_1: np.ndarray, dt_s: float) -> np.ndarray:
    """The constant camera body twist (6,) (v m/s, w rad/s, camera frame at the start) that moves
    the camera from its pose relative to the scene at the start of a step to the one at its end:
    ``log(T_o_c_0^-1 T_o_c_1) / dt`` (the inverse of :func:`catavs.geometry.se3_exp`), from the
    scene-in-camera poses T_c_o_0, T_c_o_1 (4, 4). The filters' twist when the executed motion is
    known (a robot's odometry): a UR10 holds joint velocities over a step, not the commanded
    twist (issue #14: up to 25 % apart near the damped singularity, 2 % at the start of a run)."""
    D = np.asarray(T_c_o_0, dtype=float) @ pose_inverse(np.asarray(T_c_o_1, dtype=float))
    w = so3_log(D[:3, :3])
    theta = float(np.linalg.norm(w))
    W = skew(w)
    if theta < 1e-6:  # series of (1 - cos)/theta^2 and (theta - sin)/theta^3
        b, c = 0.5 - theta**2 / 24.0, 1.0 / 6.0 - theta**2 / 120.0
    else:
        b, c = (1.0 - np.cos(theta)) / theta**2, (theta - np.sin(theta)) / theta**3
    V = np.eye(3) + b * W + c * (W @ W)
    return np.concatenate([np.linalg.solve(V, D[:3, 3]), w]) / dt_s


@dataclass
class DepthEstimator:
    """EKF on rho = 1/h per line (see the module docstring).

    h0 (k,) the initial guesses (m); rel_sigma0 the initial relative standard deviation of rho;
    sigma_n the per-component noise of a measured normal; q the process noise of rho (1/m^2 per
    second) for what the model leaves out (direction errors, a moving target).
    """

    h0: np.ndarray
    rel_sigma0: float = 0.5
    sigma_n: float = 1e-6
    q: float = 1e-6
    rho: np.ndarray = field(init=False)
    P: np.ndarray = field(init=False)
    info: np.ndarray = field(init=False)
    updates: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        h0 = np.asarray(self.h0, dtype=float).reshape(-1)
        if not (np.all(np.isfinite(h0)) and np.all(h0 > 0)):
            raise ShapeError(f"h0: the initial distances must be finite and > 0 m, got {h0}")
        self.h0 = h0
        self.rho = 1.0 / h0
        self.P = (self.rel_sigma0 * self.rho) ** 2
        self.info = np.zeros_like(self.rho)

    @property
    def h_hat(self) -> np.ndarray:
        """The estimated distances (k,) m."""
        return 1.0 / self.rho

    @property
    def h_sigma(self) -> np.ndarray:
        """Their standard deviations (k,) m (first order: ``sigma_rho / rho^2``)."""
        return np.sqrt(self.P) / self.rho**2

    def information(self) -> np.ndarray:
        """Accumulated measurement information ``sum |phi|^2 / r`` (k,) (m^2 per rho^2 unit):
        zero where the motion never excited the line's depth."""
        return self.info.copy()

    def _propagate(self, n: np.ndarray, u: np.ndarray, v: np.ndarray, dt: float) -> None:
        g = np.cross(u, n) @ v  # v . (u x n)
        F = 1.0 + 2.0 * self.rho * g * dt
        self.rho = self.rho + self.rho**2 * g * dt
        self.P = F * F * self.P + self.q * dt

    def step(self, n0: np.ndarray, n1: np.ndarray, u: np.ndarray, twist_vw: np.ndarray, dt_s: float,
             valid: np.ndarray | None = None) -> None:
        """Propagate over one control step of camera body twist ``twist_vw`` (6,) held for
        ``dt_s``, and update with the normals n0 -> n1 (k, 3) of lines with directions u (k, 3)
        (oriented consistently with n); lines not ``valid`` (k,) (or with NaN normals) are held:
        their estimate is kept and its variance grows by the process noise."""
        n0, n1, u = (np.asarray(a, dtype=float) for a in (n0, n1, u))
        ok = np.ones(self.rho.shape, bool) if valid is None else np.asarray(valid, bool).copy()
        ok &= np.isfinite(n0).all(axis=1) & np.isfinite(n1).all(axis=1) & np.isfinite(u).all(axis=1)
        v = np.asarray(twist_vw, dtype=float)[:3]
        safe0 = np.where(ok[:, None], n0, [0.0, 0.0, 1.0])
        safe1 = np.where(ok[:, None], n1, [0.0, 0.0, 1.0])
        safe_u = np.where(ok[:, None], u, [1.0, 0.0, 0.0])
        rho_before, P_before = self.rho.copy(), self.P.copy()
        self._propagate(safe0, safe_u, v, 0.5 * dt_s)
        z, phi = depth_measurement(safe0, safe1, safe_u, twist_vw, dt_s)
        r = 2.0 * self.sigma_n**2 / dt_s**2
        pp = np.sum(phi * phi, axis=1)
        P_new = 1.0 / (1.0 / self.P + pp / r)
        innov = np.sum(phi * (z - self.rho[:, None] * phi), axis=1)
        rho_new = self.rho + P_new * innov / r
        self.rho = np.where(ok, rho_new, self.rho)
        self.P = np.where(ok, P_new, self.P)
        self.info = self.info + np.where(ok, pp / r, 0.0)
        self._propagate(np.where(ok[:, None], _unit(safe0 + safe1), safe0), safe_u, v, 0.5 * dt_s)
        # lines without a measurement are held (their n is unknown): only their variance grows
        self.rho = np.where(ok, self.rho, rho_before)
        self.P = np.where(ok, self.P, P_before + self.q * dt_s)
        lo, hi = RHO_CLAMP
        rho0 = 1.0 / self.h0
        self.rho = np.clip(self.rho, lo * rho0, hi * rho0)
        bad = ~np.isfinite(self.rho) | ~np.isfinite(self.P)
        self.rho = np.where(bad, rho_before, self.rho)
        self.P = np.where(bad, P_before, self.P)
        self.updates += 1


def _skew(a: np.ndarray) -> np.ndarray:
    """[a]x (k, 3, 3) of vectors a (k, 3)."""
    z = np.zeros(a.shape[:-1])
    return np.stack([np.stack([z, -a[..., 2], a[..., 1]], -1), np.stack([a[..., 2], z, -a[..., 0]], -1),
                     np.stack([-a[..., 1], a[..., 0], z], -1)], -2)


@dataclass
class StateDepthEstimator(DepthEstimator):
    """EKF on the state ``x = (n, rho)`` per line (4 per line, lines independent): a filter on n's
    dynamics rather than on its finite differences.

    Why: :class:`DepthEstimator` treats each step's difference ``n_1 - n_0`` as an independent
    measurement, but consecutive differences share a normal, so their noise is correlated (their
    sum telescopes to ``n_N - n_0``, noise ``sqrt(2) sigma_n``, not ``sqrt(2 N) sigma_n``): it
    under-weights the data against the initial guess, and with noisy normals (sampled, image)
    ends biased towards that guess by the prior's share of the information. Here each measured
    normal is one measurement of the state, with independent noise sigma_n per component.

    Model (eq. (12) and the moment's motion, as the module docstring): ``n' = rho (v . n)(u x n)
    - w x n``, ``rho' = rho^2 v . (u x n)`` with ``u' = -w x u`` (u, given at the start of the
    step, rotated exactly: ``u(t) = exp(-[w] t) u``), integrated over the step with the classical
    Runge-Kutta rule (RK4), Jacobian ``F = I + dt A`` at the midpoint, ``A = [[rho ((u x n) v^T + (v . n)[u]x)
    - [w]x, (v . n)(u x n)], [rho^2 (v x u)^T, 2 rho v . (u x n)]]``; measurement ``n_meas = n +
    noise`` (H = [I 0], R = sigma_n^2 I), then n renormalised. The first normal of a line (or the
    first after it was not valid) initialises its n with covariance sigma_n^2 I; rho starts at
    ``1 / h0`` with relative sigma ``rel_sigma0``. Same interface as :class:`DepthEstimator`
    (``step(n0, n1, u, twist, dt)``: n0 is used only to initialise; u and the twist are the
    directions at the start of the step and the camera's body twist over it). Process noise: ``q`` on rho
    (a random walk; the arm uses 0: it lets weakly excited, biased steps overwrite well-excited
    ones), ``(sigma_n^2 / 100) dt`` on n (unmodelled motion), and the model direction's error
    ``sigma_u`` per component, which acts only while the camera translates: variance
    ``(sigma_u dt rho (v . n))^2`` per component of n and ``(sigma_u dt rho^2 |n x v|)^2`` on rho
    (from ``d(n') = rho (v . n)(du x n)``, ``d(rho') = rho^2 du . (n x v)``). ``information()``:
    the accumulated ``|(v . n)(u x n)|^2 dt^2 / sigma_n^2``; :meth:`mean_nis`: the consistency."""

    #: Per-component standard deviation of the model's line direction u (dimensionless; 0: u
    #: exact). It enters the propagation as motion-proportional process noise (see :meth:`step`).
    sigma_u: float = 0.0
    #: Relative error of the modelled motion of n (dimensionless; 0: the model exact): a camera
    #: calibration known to about this fraction lifts normals whose motion departs from eq. (12)'s
    #: by about that fraction of it. Process noise ``(sigma_flow |n'| dt)^2`` per component of n.
    sigma_flow: float = 0.0
    n_state: np.ndarray = field(init=False)
    S: np.ndarray = field(init=False)
    nis: np.ndarray = field(init=False)
    nis_count: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        k = self.rho.size
        self.n_state = np.full((k, 3), np.nan)
        self.S = np.zeros((k, 4, 4))
        self.S[:, 3, 3] = self.P
        self.nis = np.zeros(k)
        self.nis_count = np.zeros(k, dtype=int)

    def mean_nis(self) -> np.ndarray:
        """Mean normalised innovation squared ``nu^T Sn^-1 nu`` (k,) over the updates of each line
        (NaN before any): about 2 for a consistent filter (the unit normal's innovation has two
        degrees of freedom), far above when the model or the noise is wrong."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.nis_count > 0, self.nis / np.maximum(self.nis_count, 1), np.nan)

    def _f(self, n: np.ndarray, rho: np.ndarray, u: np.ndarray, v: np.ndarray, w: np.ndarray):
        p = np.cross(u, n)
        vn = n @ v
        return rho[:, None] * vn[:, None] * p - np.cross(w, n), rho**2 * (p @ v)

    def step(self, n0: np.ndarray, n1: np.ndarray, u: np.ndarray, twist_vw: np.ndarray, dt_s: float,
             valid: np.ndarray | None = None) -> None:
        n0, n1, u = (np.asarray(a, dtype=float) for a in (n0, n1, u))
        tw = np.asarray(twist_vw, dtype=float)
        if n0.shape != n1.shape or n0.shape != u.shape or n0.shape != (self.rho.size, 3) or tw.shape != (6,):
            raise ShapeError(f"n0 {n0.shape}, n1 {n1.shape}, u {u.shape}: expected ({self.rho.size}, 3); "
                             f"twist {tw.shape}: (6,)")
        ok = np.ones(self.rho.shape, bool) if valid is None else np.asarray(valid, bool).copy()
        ok &= np.isfinite(n1).all(axis=1) & np.isfinite(u).all(axis=1)
        fresh = ok & ~np.isfinite(self.n_state).all(axis=1)
        start = np.where(np.isfinite(n0).all(axis=1, keepdims=True), n0, n1)
        self.n_state = np.where(fresh[:, None], start, self.n_state)
        self.S[fresh, :3, :3] = self.sigma_n**2 * np.eye(3)
        self.S[fresh, :3, 3] = self.S[fresh, 3, :3] = 0.0
        v, w = tw[:3], tw[3:]
        rho_before, S_before, n_before = self.rho.copy(), self.S.copy(), self.n_state.copy()
        n = np.where(ok[:, None], self.n_state, [0.0, 0.0, 1.0])
        uu = np.where(ok[:, None], u, [1.0, 0.0, 0.0])
        uu = _unit(uu - np.sum(uu * n, axis=-1, keepdims=True) * n)
        # predict (classical RK4) and the Jacobian at the midpoint. u is the direction at the start
        # of the step and moves too, u' = -w x u: u(t) = exp(-[w] t) u, exactly (issue #14: held
        # fixed, as before, the prediction was only first-order in w dt, the midpoint rule RK2
        # left O((|twist| dt)^3) per step: both far above exact mode's sigma_n = 1e-6)
        u_mid, u_end = uu @ so3_exp(-0.5 * dt_s * w).T, uu @ so3_exp(-dt_s * w).T
        k1n, k1r = self._f(n, self.rho, uu, v, w)
        n_mid, rho_mid = n + 0.5 * dt_s * k1n, self.rho + 0.5 * dt_s * k1r
        k2n, k2r = self._f(n_mid, rho_mid, u_mid, v, w)
        k3n, k3r = self._f(n + 0.5 * dt_s * k2n, self.rho + 0.5 * dt_s * k2r, u_mid, v, w)
        k4n, k4r = self._f(n + dt_s * k3n, self.rho + dt_s * k3r, u_end, v, w)
        n_pred = n + (dt_s / 6.0) * (k1n + 2.0 * k2n + 2.0 * k3n + k4n)
        rho_pred = self.rho + (dt_s / 6.0) * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
        uu = u_mid
        p, vn = np.cross(uu, n_mid), n_mid @ v
        A = np.zeros((n.shape[0], 4, 4))
        A[:, :3, :3] = rho_mid[:, None, None] * (p[:, :, None] * v[None, None, :] + vn[:, None, None] * _skew(uu)) \
            - _skew(np.broadcast_to(w, n.shape))
        A[:, :3, 3] = vn[:, None] * p
        A[:, 3, :3] = rho_mid[:, None] ** 2 * np.cross(v, uu)
        A[:, 3, 3] = 2.0 * rho_mid * (p @ v)
        F = np.eye(4) + dt_s * A
        Q = np.zeros((4, 4))
        Q[:3, :3] = (self.sigma_n**2 / 100.0) * dt_s * np.eye(3)
        Q[3, 3] = self.q * dt_s
        S = F @ self.S @ np.swapaxes(F, -1, -2) + Q
        if self.sigma_u > 0:  # u's error moves the prediction only while the camera translates:
            # d(n') = rho (v . n)(du x n), d(rho') = rho^2 du . (n x v), each over dt
            var_n = (self.sigma_u * dt_s * rho_mid * vn) ** 2
            var_r = (self.sigma_u * dt_s * rho_mid**2 * np.linalg.norm(np.cross(n_mid, v), axis=1)) ** 2
            S[:, :3, :3] += var_n[:, None, None] * np.eye(3)
            S[:, 3, 3] += var_r
        if self.sigma_flow > 0:  # a calibration error: the lifted normals' motion off by a fraction of n'
            var_f = (self.sigma_flow * dt_s * np.linalg.norm(k2n, axis=1)) ** 2
            S[:, :3, :3] += var_f[:, None, None] * np.eye(3)
        # update with the measured normal (oriented like the prediction)
        meas = np.where((np.sum(n1 * n_pred, axis=1) < 0)[:, None], -n1, n1)
        meas = np.where(ok[:, None], meas, n_pred)
        Sn = S[:, :3, :3] + self.sigma_n**2 * np.eye(3)
        G = np.linalg.solve(Sn, S[:, :3, :])  # (k, 3, 4): Sn^-1 H S
        gain = np.swapaxes(G, -1, -2)  # K = S H^T Sn^-1 (S, Sn symmetric)
        innov = meas - n_pred
        nis = np.einsum("ki,ki->k", innov, np.linalg.solve(Sn, innov[:, :, None])[:, :, 0])
        self.nis = self.nis + np.where(ok, nis, 0.0)
        self.nis_count = self.nis_count + ok
        x = np.concatenate([n_pred, rho_pred[:, None]], axis=1) + np.einsum("kij,kj->ki", gain, innov)
        S_new = S - gain @ S[:, :3, :]
        S_new = 0.5 * (S_new + np.swapaxes(S_new, -1, -2))
        self.n_state = np.where(ok[:, None], _unit(x[:, :3]), n_before)
        self.rho = np.where(ok, x[:, 3], rho_before)
        self.S = np.where(ok[:, None, None], S_new, S_before)
        self.S[~ok, 3, 3] += self.q * dt_s
        self.n_state[~ok] = np.nan  # re-initialised from the next valid normal
        self.info = self.info + np.where(ok, np.sum((vn[:, None] * p) ** 2, axis=1) * dt_s**2 / self.sigma_n**2, 0.0)
        lo, hi = RHO_CLAMP
        rho0 = 1.0 / self.h0
        self.rho = np.clip(self.rho, lo * rho0, hi * rho0)
        bad = ~np.isfinite(self.rho) | ~np.isfinite(self.S).all(axis=(1, 2))
        self.rho = np.where(bad, rho_before, self.rho)
        self.S[bad] = S_before[bad]
        self.P = self.S[:, 3, 3].copy()
        self.updates += 1


def depth_topic(robot: str) -> str:
    """The topic of the online depth estimates (``catavs.DepthEstimate``) of ``robot`` ("arm" or
    "pioneer"): published by the Pioneer's controller service, written by ``catavs sim --out``."""
    from catavs.recording.topics import pipeline_keys  # the one table of topics

    return pipeline_keys(robot).depth


def horizontal_line_direction(n: np.ndarray) -> np.ndarray:
    """Direction u (..., 3) of a horizontal line above the camera (the Pioneer's ceiling line,
    camera Z up) from its unit normal n (..., 3): ``u = (n_y, -n_x, 0) / |.|``, the sign making
    (n, u) consistent with the closest point above the camera (``(u x n)_z > 0``, ``h n = P x u``).
    Undefined (NaN) when the plane is horizontal (n = +-Z: the camera in the line's plane)."""
    n = np.asarray(n, dtype=float)
    u = np.stack([n[..., 1], -n[..., 0], np.zeros(n.shape[:-1])], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return u / np.linalg.norm(u, axis=-1, keepdims=True)


__all__ = ["DepthEstimator", "StateDepthEstimator", "depth_measurement", "depth_topic", "horizontal_line_direction",
           "RHO_CLAMP", "executed_body_twist"]
