"""The benchmarks' one statistics helper: percentiles of timing samples, and the JSON shape of a figure.

Every bench in :mod:`catavs.bench` reduces its samples here, so a figure means the same thing in
every ``catavs bench ... --json``:

* a percentile is numpy's (``np.percentile``, linear interpolation between the closest ranks) of
  the samples times ``scale`` (``1e3``: seconds to ms, ``1e6``: seconds to us);
* ``None`` samples (a message that carried no latency) are left out, and no sample gives the figure
  ``None`` (JSON ``null``), never NaN and never an error;
* a summary is a flat dict ``{"n": count, "p50_<unit>": ..., "p99_<unit>": ..., "max_<unit>": ...}``
  (``unit=""`` gives the bare keys ``"p50"``, ``"p99"``).

Figures are printed, never asserted (tests check this helper's arithmetic, not any timing).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ["mean", "median", "percentile", "samples_array", "summary"]


def samples_array(samples: Iterable[float | None], scale: float = 1.0) -> np.ndarray:
    """The samples that are not ``None``, times ``scale``, as a float array, shape (n,)."""
    a = np.asarray([x for x in samples if x is not None], dtype=float).reshape(-1)
    return a * scale if scale != 1.0 else a


def _check_q(q: float) -> None:
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile: q must be in [0, 100], got {q}")


def percentile(samples: Iterable[float | None], q: float, scale: float = 1.0) -> float | None:
    """The ``q``-th percentile (0..100) of ``samples`` times ``scale``; None without samples."""
    _check_q(q)
    a = samples_array(samples, scale)
    return float(np.percentile(a, q)) if a.size else None


def median(samples: Iterable[float | None], scale: float = 1.0) -> float | None:
    """The median (50th percentile) of ``samples`` times ``scale``; None without samples."""
    return percentile(samples, 50.0, scale)


def mean(samples: Iterable[float | None], scale: float = 1.0) -> float | None:
    """The arithmetic mean of ``samples`` times ``scale``; None without samples."""
    a = samples_array(samples, scale)
    return float(a.mean()) if a.size else None


def _key(name: str, unit: str) -> str:
    return f"{name}_{unit}" if unit else name


def summary(samples: Iterable[float | None], qs: Sequence[float] = (50, 99), *, unit: str = "ms",
            scale: float = 1.0, count: bool = True, maximum: bool = False) -> dict:
    """The figure of a set of samples: ``{"n", "p<q>_<unit>" for q in qs, "max_<unit>"}``.

    ``count``/``maximum`` include ``n`` (number of samples kept) and the largest sample; without
    samples every value but ``n`` is None. Keys are ``p50``, ``p99``, ``p99.9`` (``f"p{q:g}"``)."""
    a = samples_array(samples, scale)
    out: dict = {"n": int(a.size)} if count else {}
    for q in qs:
        _check_q(q)
        out[_key(f"p{q:g}", unit)] = float(np.percentile(a, q)) if a.size else None
    if maximum:
        out[_key("max", unit)] = float(a.max()) if a.size else None
    return out
