"""Gains for the task function's exponential decay (eq. (20)): constant or adaptive."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ConstantGain:
    """lambda (1/s), the same at every error."""

    value: float

    def __call__(self, error_inf_norm: float) -> float:
        return self.value

    def values(self, error_inf_norm: np.ndarray) -> np.ndarray:
        """Batched: lambda for each of many errors (...,) -> (...,)."""
        return np.full(np.shape(error_inf_norm), float(self.value))


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: large near convergence, small for large errors.

    ``lambda(x) = (l0 - linf) exp(-slope0 x / (l0 - linf)) + linf`` with x the infinity norm of the
    task error, ``l0 = lambda(0)``, ``linf = lambda(inf)``, ``slope0 = -lambda'(0)``.
    """

    at_zero: float
    at_infinity: float
    slope_at_zero: float

    def __call__(self, error_inf_norm: float) -> float:
        a = self.at_zero - self.at_infinity
        if a <= 0:
            return self.at_infinity
        return float(a * np.exp(-self.slope_at_zero * error_inf_norm / a) + self.at_infinity)

    def values(self, error_inf_norm: np.ndarray) -> np.ndarray:
        """Batched: lambda for each of many errors (...,) -> (...,), the same formula as a call."""
        x = np.asarray(error_inf_norm, dtype=float)
        a = self.at_zero - self.at_infinity
        if a <= 0:
            return np.full(x.shape, float(self.at_infinity))
        return a * np.exp(-self.slope_at_zero * x / a) + self.at_infinity


def gain_from_spec(spec) -> ConstantGain | AdaptiveGain:
    """The gain a scenario's ``control.gain`` describes (``kind`` constant or adaptive)."""
    if spec.kind == "constant":
        return ConstantGain(spec.value)
    return AdaptiveGain(spec.at_zero, spec.at_infinity, spec.slope_at_zero)
