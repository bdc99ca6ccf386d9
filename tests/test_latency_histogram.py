"""catavs.runtime.latency: run-long percentiles in constant memory, against numpy's exact ones."""

import numpy as np
import pytest

from catavs.runtime.latency import HI_S, LO_S, REL_WIDTH, LatencyHistogram


@pytest.mark.parametrize("seed", range(5))
def test_percentiles_match_numpy_within_the_bin_width(seed):
    rng = np.random.default_rng(seed)
    x = rng.lognormal(np.log(5e-3), 0.8, int(rng.integers(1, 20000)))  # ms-scale latencies, seconds
    h = LatencyHistogram()
    for v in x:
        h.add(float(v))
    assert h.count == x.size and h.counts.sum() == x.size
    for q in (0, 1, 50, 90, 99, 100):
        exact = np.percentile(x, q, method="nearest")
        assert h.percentile(q) == pytest.approx(exact, rel=REL_WIDTH / 2 + 1e-12)


def test_memory_is_constant_whatever_the_number_of_samples():
    h = LatencyHistogram()
    before = h.counts.nbytes
    for v in np.linspace(1e-4, 0.2, 100_000):
        h.add(float(v))
    assert h.counts.nbytes == before and h.count == 100_000


def test_out_of_range_values_are_clamped_and_counted_and_nan_is_refused():
    h = LatencyHistogram()
    assert h.percentile(50) is None  # nothing counted yet
    h.add(0.0)
    h.add(-1.0)  # a clock that stepped back
    h.add(HI_S * 10)
    assert (h.underflow, h.overflow, h.count) == (2, 1, 3)
    assert h.percentile(0) == pytest.approx(LO_S, rel=REL_WIDTH)
    assert h.percentile(100) == pytest.approx(HI_S, rel=REL_WIDTH)
    with pytest.raises(ValueError, match="NaN"):
        h.add(float("nan"))
    with pytest.raises(ValueError, match="q must be"):
        h.percentile(101)
    assert h.count == 3


def test_one_sample_is_every_percentile():
    h = LatencyHistogram()
    h.add(0.0042)
    assert h.percentile(1) == h.percentile(99) == pytest.approx(0.0042, rel=REL_WIDTH / 2)


def test_the_real_time_driver_reports_the_runs_percentiles_from_the_histogram(monkeypatch):
    from catavs.schemas import ArmCommandMessage, RunEnd
    from services.simulator import SimulatorParams, SimulatorService

    drv = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand", mode="realtime"))
    now = [1000.0]
    monkeypatch.setattr("services.realtime_driver.time.monotonic", lambda: now[0])
    rng = np.random.default_rng(1)
    latencies = rng.lognormal(np.log(4e-3), 0.5, 300)
    for step, lat in enumerate(latencies):  # each command answers its own view, ``lat`` seconds later
        drv.step = step
        drv._view_sent[step] = now[0]
        now[0] += float(lat)
        drv._command(ArmCommandMessage.model_construct(step=step, hold=False))
        now[0] += 0.01
    assert drv._latency.count == 300 and drv._latency.counts.nbytes == LatencyHistogram().counts.nbytes
    end = next(m for _, m in drv._end(False, "test") if isinstance(m, RunEnd))
    ms = latencies * 1e3
    assert end.frame_to_command_p50_ms == pytest.approx(np.percentile(ms, 50, method="nearest"), rel=REL_WIDTH)
    assert end.frame_to_command_p99_ms == pytest.approx(np.percentile(ms, 99, method="nearest"), rel=REL_WIDTH)
    assert end.commanded_frames == 300
