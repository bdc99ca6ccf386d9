"""Run-long latency percentiles in constant memory: a log-binned histogram.

The real-time driver reports the frame-to-command latency of a whole run (``RunEnd``'s p50 / p99).
Keeping every sample grows without bound (one float per command: ~0.6 MB per 18 000 commands,
measured in a 10-minute soak; a day at 60 frames/s would be ~160 MB). This histogram keeps a fixed
array of counts over logarithmic bins instead: bin i holds [LO r^i, LO r^(i+1)) seconds with
r = 1 + REL_WIDTH, so a percentile is known to within REL_WIDTH / 2 of the value (relative); values
below LO fall in the first bin, above HI in the last, both counted (``underflow``, ``overflow``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LatencyHistogram"]

LO_S = 1e-6        # 1 us: the smallest latency resolved
HI_S = 1e3         # 1000 s: the largest
REL_WIDTH = 0.005  # each bin 0.5 % wide: percentiles to +-0.25 %


class LatencyHistogram:
    """Counts of latencies (seconds) in log bins; percentiles within ``REL_WIDTH / 2`` (relative)."""

    def __init__(self) -> None:
        self._log_r = math.log1p(REL_WIDTH)
        self.n_bins = int(math.ceil(math.log(HI_S / LO_S) / self._log_r))
        self.counts = np.zeros(self.n_bins, np.int64)
        self.count = self.underflow = self.overflow = 0

    def add(self, seconds: float) -> None:
        """Count one latency; NaN is refused (ValueError), values out of [LO_S, HI_S) are clamped."""
        if seconds != seconds:
            raise ValueError("LatencyHistogram.add: NaN latency")
        if seconds < LO_S:
            i, self.underflow = 0, self.underflow + 1
        elif seconds >= HI_S:
            i, self.overflow = self.n_bins - 1, self.overflow + 1
        else:
            i = min(int(math.log(seconds / LO_S) / self._log_r), self.n_bins - 1)
        self.counts[i] += 1
        self.count += 1

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100), seconds: the geometric centre of the bin holding the
        sample of rank round(q / 100 (n - 1)) (numpy's "nearest"); None when nothing was counted."""
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"percentile: q must be in [0, 100], got {q}")
        if self.count == 0:
            return None
        rank = int(round(q / 100.0 * (self.count - 1)))
        i = int(np.searchsorted(np.cumsum(self.counts), rank + 1))
        return LO_S * math.exp((i + 0.5) * self._log_r)
