"""3-D straight lines in Euclidean Plücker coordinates and their catadioptric images.

A line through point P with unit direction u is ``(n, u, h)`` with ``h n = P x u`` (Section II-B):
n is the unit normal of the interpretation plane (through the line and the mirror centre), h > 0 the
distance from the line to the centre. A line through the centre (h = 0) has no interpretation
plane: it is rejected with :class:`~catavs.errors.GeometryError`.

Sign convention (ERRATA 3): features fix ``n_z > 0`` (eq. (7)). :meth:`PluckerLine.canonical`
flips n *and* u together, which keeps ``h n = P x u`` and so the interaction matrix valid.

Image of a line (eqs. (3)-(4)): the conic ``x^T Omega x = 0`` in normalised coordinates, with
``alpha = 1 - xi^2``. In pixels, ``Omega_px = K^-T Omega K^-1``. Normalising by ``A5 = n_z^2`` (eq.
(5)) is undefined when ``n_z = 0`` (the mirror axis lies in the interpretation plane): the image is
then the straight line ``n_x x + n_y y = 0`` through the principal point, and the Frobenius
normalisation, defined everywhere, is the one to use.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from catavs.errors import GeometryError, ShapeError
from catavs.geometry import cross3, rotate_vectors, transform_points

#: Below this distance (m) a line is taken to pass through the mirror centre.
MIN_LINE_DISTANCE_M = 1e-9
#: Below this |n_z| the A5 normalisation (eq. (5)) is degenerate.
DEGENERATE_NZ = 1e-9


def _unit(v: np.ndarray, min_norm: float, error: str) -> np.ndarray:
    """``v / |v|`` for vectors v (..., 3); ``GeometryError(error)`` where any ``|v| < min_norm``
    (a vector that short has no direction)."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(norm < min_norm):
        raise GeometryError(error)
    return v / norm


@dataclass(frozen=True)
class PluckerLine:
    """A 3-D line (or a batch of lines): n (..., 3), u (..., 3), h (...,) metres.

    Invariants: |n| = |u| = 1, n . u = 0, h > 0, ``h n = P x u`` for any point P of the line.
    """

    n: np.ndarray
    u: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.n, dtype=float)
        u = np.asarray(self.u, dtype=float)
        h = np.asarray(self.h, dtype=float)
        if n.shape[-1:] != (3,) or u.shape != n.shape or h.shape != n.shape[:-1]:
            raise ShapeError(f"PluckerLine: n {n.shape}, u {u.shape}, h {h.shape} do not agree")
        if np.any(~np.isfinite(h)) or np.any(h < MIN_LINE_DISTANCE_M):
            raise GeometryError(
                "a line passes through the mirror centre (h = 0): it has no interpretation plane"
            )
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "h", h)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_point_direction(cls, P: np.ndarray, u: np.ndarray) -> PluckerLine:
        """Line through P (..., 3) with direction u (..., 3) (normalised here)."""
        P = np.asarray(P, dtype=float)
        u = _unit(np.asarray(u, dtype=float), 1e-12, "a line direction u is zero")
        return cls._from_moment(cross3(P, u), u)

    @classmethod
    def _from_moment(cls, m: np.ndarray, u: np.ndarray) -> PluckerLine:
        """Line from its moment ``m = P x u`` and unit direction; rejects lines through the centre."""
        h = np.sqrt(np.sum(m * m, axis=-1))
        if np.any(h < MIN_LINE_DISTANCE_M):
            raise GeometryError(
                "a line passes through the mirror centre (h = 0): it has no interpretation plane"
            )
        return cls(m / h[..., None], u, h)

    @classmethod
    def from_normal_direction(cls, n: np.ndarray, u: np.ndarray, h: np.ndarray) -> PluckerLine:
        """Line from a (possibly slightly non-orthogonal) normal n, direction u and distance h.

        u is re-orthogonalised against n (Gram-Schmidt) and both are normalised, so data quoted to
        three decimals (the paper's Section III-B) gives a valid line.
        """
        n = _unit(np.asarray(n, dtype=float), 1e-12, "a line normal n is zero")
        u = np.asarray(u, dtype=float)
        u = u - np.sum(u * n, axis=-1, keepdims=True) * n
        u = _unit(u, 1e-9, "a line direction u is parallel to its normal n")
        return cls(n, u, np.asarray(h, dtype=float))

    # ------------------------------------------------------------------ derived quantities
    @property
    def moment(self) -> np.ndarray:
        """``m = h n = P x u`` (..., 3)."""
        return self.h[..., None] * self.n

    @property
    def closest_point(self) -> np.ndarray:
        """The point of the line nearest the origin, ``h (u x n)`` (..., 3)."""
        return self.h[..., None] * cross3(self.u, self.n)

    def points(self, t_m: np.ndarray) -> np.ndarray:
        """Points ``closest_point + t u`` for abscissae t (..., M) -> (..., M, 3)."""
        t_m = np.asarray(t_m, dtype=float)
        return self.closest_point[..., None, :] + t_m[..., None] * self.u[..., None, :]

    def transformed(self, T_b_a: np.ndarray) -> PluckerLine:
        """The same line expressed in frame b, given the line in frame a and ``T_b_a`` (4, 4).

        ``u_b = R u_a``, ``P_b = R P_a + t``, so ``h_b n_b = R (h_a n_a) + t x u_b``.
        """
        u_b = rotate_vectors(T_b_a, self.u)
        P_b = transform_points(T_b_a, self.closest_point)
        return PluckerLine._from_moment(cross3(P_b, u_b), u_b)

    def canonical(self) -> PluckerLine:
        """The line with n and u flipped together where ``n_z < 0`` (ERRATA 3)."""
        sign = np.where(self.n[..., 2] < 0, -1.0, 1.0)[..., None]
        return PluckerLine(sign * self.n, sign * self.u, self.h)

    def __getitem__(self, idx) -> PluckerLine:
        return PluckerLine(self.n[idx], self.u[idx], self.h[idx])

    def __len__(self) -> int:
        return 0 if self.n.ndim == 1 else self.n.shape[0]


def stack_lines(lines: list[PluckerLine]) -> PluckerLine:
    """Stack single lines into a batch."""
    return PluckerLine(
        np.stack([ln.n for ln in lines]), np.stack([ln.u for ln in lines]), np.stack([ln.h for ln in lines])
    )


# ---------------------------------------------------------------------- image conics
def conic_normalized(n: np.ndarray, xi: float) -> np.ndarray:
    """The image conic Omega of eq. (3) in normalised coordinates (up to scale).

    Parameters: n (..., 3) interpretation-plane normal(s), xi the mirror parameter.
    Returns: Omega (..., 3, 3), symmetric; ``[x, y, 1] Omega [x, y, 1]^T = 0`` on the image.
    """
    n = np.asarray(n, dtype=float)
    if n.shape[-1:] != (3,):
        raise ShapeError(f"n: expected shape (..., 3), got {n.shape}")
    alpha = 1.0 - xi * xi
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    O = np.empty(n.shape[:-1] + (3, 3))
    O[..., 0, 0] = alpha * nx * nx - nz * nz * xi * xi
    O[..., 1, 1] = alpha * ny * ny - nz * nz * xi * xi
    O[..., 0, 1] = O[..., 1, 0] = alpha * nx * ny
    O[..., 0, 2] = O[..., 2, 0] = nx * nz
    O[..., 1, 2] = O[..., 2, 1] = ny * nz
    O[..., 2, 2] = nz * nz
    return O


def conic_pixels(n: np.ndarray, xi: float, K: np.ndarray) -> np.ndarray:
    """The image conic in pixel coordinates: ``K^-T Omega K^-1`` (..., 3, 3), Frobenius-normalised."""
    Ki = np.linalg.inv(np.asarray(K, dtype=float))
    O = Ki.T @ conic_normalized(n, xi) @ Ki
    return normalize_conic(O, "frobenius")


def conic_to_normalized(Omega_px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """A pixel conic expressed in normalised coordinates with intrinsics K: ``K^T Omega_px K``."""
    K = np.asarray(K, dtype=float)
    return K.T @ np.asarray(Omega_px, dtype=float) @ K


def normalize_conic(Omega: np.ndarray, by: str = "A5") -> np.ndarray:
    """Normalise a conic (..., 3, 3).

    ``by="A5"``: divide by ``Omega[2, 2]`` (eq. (5)); entries where ``|A5|`` is below 1e-12 times
    the Frobenius norm are degenerate and come back NaN (use :func:`is_degenerate_a5`).
    ``by="frobenius"``: unit Frobenius norm with ``A5 >= 0`` (defined for every non-zero conic).
    """
    Omega = np.asarray(Omega, dtype=float)
    fro = np.linalg.norm(Omega, axis=(-2, -1))
    if by == "frobenius":
        sign = np.where(Omega[..., 2, 2] < 0, -1.0, 1.0)
        return Omega * (sign / np.where(fro > 0, fro, 1.0))[..., None, None]
    if by == "A5":
        a5 = Omega[..., 2, 2]
        degenerate = np.abs(a5) <= 1e-12 * fro
        safe = np.where(degenerate, 1.0, a5)
        return np.where(degenerate[..., None, None], np.nan, Omega / safe[..., None, None])
    raise ValueError(f"unknown normalisation {by!r} (use 'A5' or 'frobenius')")


def is_degenerate_a5(n: np.ndarray, tol: float = DEGENERATE_NZ) -> np.ndarray:
    """True where ``|n_z| <= tol``: the image is a straight line through the principal point."""
    return np.abs(np.asarray(n, dtype=float)[..., 2]) <= tol


class ConicKind(str, Enum):
    """What a line's image is, from the sign of the 2x2 minor of Omega."""

    CIRCLE = "circle"
    ELLIPSE = "ellipse"
    PARABOLA = "parabola"
    HYPERBOLA = "hyperbola"
    STRAIGHT_LINE = "straight line"


def line_image_kind(n: np.ndarray, xi: float, tol: float = 1e-9) -> ConicKind:
    """Classify the image of one line (n (3,)) in normalised coordinates.

    ``n_z = 0``: straight line (degenerate branch). Otherwise the sign of
    ``A0 A1 - A2^2 = n_z^2 xi^2 (xi^2 n_z^2 - alpha (n_x^2 + n_y^2))``;
    a circle when ``xi = 1`` or the plane is fronto-parallel (``n_x = n_y = 0``).
    """
    n = np.asarray(n, dtype=float)
    if abs(n[2]) <= tol:
        return ConicKind.STRAIGHT_LINE
    if xi <= tol:  # perspective: the image is a straight line, the conic degenerates
        return ConicKind.STRAIGHT_LINE
    alpha = 1.0 - xi * xi
    if abs(alpha) <= tol or np.hypot(n[0], n[1]) <= tol:
        return ConicKind.CIRCLE
    disc = xi * xi * n[2] ** 2 - alpha * (n[0] ** 2 + n[1] ** 2)
    scale = max(xi * xi * n[2] ** 2, alpha * (n[0] ** 2 + n[1] ** 2))
    if abs(disc) <= tol * scale:
        return ConicKind.PARABOLA
    return ConicKind.ELLIPSE if disc > 0 else ConicKind.HYPERBOLA
