"""The benchmarks' one statistics helper (catavs.bench.stats) and the JSON shapes built on it.

Arithmetic only: percentiles are checked against the order statistics computed by hand (linear
interpolation between closest ranks), never a timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from catavs.bench import stats


def _by_hand(x: list[float], q: float) -> float:
    """The q-th percentile by linear interpolation between closest ranks (numpy's default)."""
    s = sorted(x)
    pos = (len(s) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


@pytest.mark.parametrize("seed", range(20))
def test_percentile_matches_rank_interpolation(seed):
    rng = np.random.default_rng(seed)
    x = list(rng.exponential(3.0, int(rng.integers(1, 200))))
    for q in (0, 1, 25, 50, 90, 99, 99.9, 100):
        assert stats.percentile(x, q) == pytest.approx(_by_hand(x, q), rel=1e-12, abs=1e-15)
    assert stats.median(x) == pytest.approx(_by_hand(x, 50), rel=1e-12)
    assert stats.mean(x) == pytest.approx(math.fsum(x) / len(x), rel=1e-12)


def test_scale_multiplies_every_figure():
    x = [0.001, 0.004, 0.002, 0.010]
    assert stats.median(x, 1e3) == pytest.approx(3.0)
    assert stats.percentile(x, 90, 1e6) == pytest.approx(1e6 * _by_hand(x, 90))
    assert stats.mean(x, 1e3) == pytest.approx(4.25)
    assert stats.summary(x, scale=1e3, maximum=True)["max_ms"] == pytest.approx(10.0)


def test_single_sample_is_every_percentile():
    assert [stats.percentile([7.5], q) for q in (0, 50, 99, 100)] == [7.5] * 4


def test_no_samples_gives_none_not_nan():
    for empty in ([], [None, None], np.array([])):
        assert stats.percentile(empty, 50) is None
        assert stats.median(empty) is None
        assert stats.mean(empty) is None
        assert stats.summary(empty, maximum=True) == {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}


def test_none_samples_are_left_out():
    x = [None, 1.0, None, 3.0, 2.0]
    assert stats.median(x) == 2.0
    assert stats.summary(x, maximum=True) == {"n": 3, "p50_ms": 2.0, "p99_ms": pytest.approx(_by_hand([1, 2, 3], 99)),
                                              "max_ms": 3.0}


def test_summary_key_shapes():
    x = [1.0, 2.0, 3.0, 4.0]
    assert list(stats.summary(x)) == ["n", "p50_ms", "p99_ms"]
    assert list(stats.summary(x, unit="", count=False)) == ["p50", "p99"]
    assert list(stats.summary(x, (50, 90, 99.9), unit="us")) == ["n", "p50_us", "p90_us", "p99.9_us"]
    assert all(isinstance(v, float) for k, v in stats.summary(x, maximum=True).items() if k != "n")


@pytest.mark.parametrize("q", [-1, 100.5, float("nan")])
def test_bad_percentile_is_refused(q):
    with pytest.raises(ValueError, match="q must be in"):
        stats.percentile([1.0, 2.0], q)
    with pytest.raises(ValueError, match="q must be in"):
        stats.summary([], (50, q))


def test_shm_bench_moved_and_runtime_keeps_the_pool():
    """bench_shm_hop lives in the benchmarks package; the runtime module keeps the SHM pool only."""
    import catavs.bench.shm as bench_shm
    import catavs.runtime.shm as runtime_shm

    assert callable(bench_shm.bench_shm_hop)
    assert not hasattr(runtime_shm, "bench_shm_hop")
    assert {"ShmPayloads", "router_json5", "shm_config"} <= set(runtime_shm.__all__)


def test_control_bench_figures_keep_their_keys():
    from catavs.bench.control import bench_control

    out = bench_control(repeats=50)
    for name in ("ibvs_step", "full_step", "full_step_lean", "core_matvec"):
        med, p90 = out[f"{name}_median_us"], out[f"{name}_p90_us"]
        assert isinstance(med, float) and isinstance(p90, float) and 0.0 < med <= p90
    assert out["timer_overhead_us"] >= 0.0
