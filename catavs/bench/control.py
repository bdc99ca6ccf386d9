"""Benchmarks for ``catavs bench control``: figures to print, never asserted.

* :func:`bench_control`: time of one control step with the four lines of the ``arm-eye-in-hand``
  scenario (``L_hat`` at the desired pose, pseudo-inverted once by ``prepare_model``), and of a
  "full step" that also measures exact features of the four lines moved by a pose
  (``PluckerLine.transformed`` + ``features_from_normal``) before ``ibvs_step``.
* :func:`bench_study`: throughput of the batched convergence study (:mod:`catavs.study`).

The issue's targets (not checked here): a control step <= 10 us; 10,000 runs x 500 steps <= 60 s
on two cores.
"""

from __future__ import annotations

import os
import time

import numpy as np

from catavs.bench.stats import median, percentile
from catavs.control.gains import gain_from_spec
from catavs.control.ibvs import IBVSConfig, InteractionModel, ibvs_step, prepare_model
from catavs.features import features_from_normal, stack_rows
from catavs.geometry import pose_inverse
from catavs.runner.arm import build_lines, model_lines, perturb_directions
from catavs.scenario import load_scenario

BENCH_SCENARIO = "arm-eye-in-hand"


def _stats_us(samples_s: np.ndarray) -> tuple[float, float]:
    """Median and 90th percentile (us) of call times in seconds (:mod:`catavs.bench.stats`)."""
    return median(samples_s, 1e6), percentile(samples_s, 90, 1e6)


def _time_calls(fn, repeats: int, warmup: int = 200) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    clock = time.perf_counter
    for i in range(repeats):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out


def bench_control(repeats: int = 20000) -> dict:
    """Median and 90th percentile (us) of one control step with four lines.

    ``ibvs_step``: s measured at the scenario's initial pose, s* at the desired pose, model desired
    (prepared once). ``full_step``: ``lines.transformed(T_c_w)`` + ``features_from_normal`` +
    ``ibvs_step``. ``full_step_lean``: the same with the lines moved by plain numpy on their
    moments (no PluckerLine validation). ``core_matvec``: just ``L_hat^+ (s - s*)`` (the arithmetic floor).
    ``timer_overhead``: an empty timed call (not subtracted from the others).
    """
    repeats = int(repeats)
    sc = load_scenario(BENCH_SCENARIO)
    lines_o = build_lines(sc)
    canon = lines_o.canonical()
    s_star_k, _ = features_from_normal(canon.n)
    s_star = s_star_k.reshape(-1)
    rng = np.random.default_rng(sc.seed)
    u_est = perturb_directions(lines_o.u, sc.line_direction_error, rng)
    desired = prepare_model(stack_rows(model_lines(s_star_k, u_est, canon.h, canon.u)))
    config = IBVSConfig(gain_from_spec(sc.control.gain), InteractionModel.DESIRED,
                        sc.control.max_linear_mps, sc.control.max_angular_radps)
    T_c_w = pose_inverse(sc.displacement.matrix())
    s = features_from_normal(lines_o.transformed(T_c_w).n)[0].reshape(-1)
    L_pinv = desired.L_pinv

    def step() -> None:
        ibvs_step(s, s_star, config, desired)

    def full() -> None:
        s_k, _ = features_from_normal(lines_o.transformed(T_c_w).n)
        ibvs_step(s_k.reshape(-1), s_star, config, desired)

    R_cw, t_cw = T_c_w[:3, :3], T_c_w[:3, 3]
    m_o, u_o = lines_o.moment, lines_o.u

    def lean_features() -> np.ndarray:
        tx, ty, tz = t_cw
        t_skew = np.array([[0.0, -tz, ty], [tz, 0.0, -tx], [-ty, tx, 0.0]])
        # h_c n_c = R (h n) + t x (R u) for all lines at once; s is invariant to the scale of n
        m_c = m_o @ R_cw.T + u_o @ (t_skew @ R_cw).T
        return features_from_normal(m_c)[0]

    def lean() -> None:
        ibvs_step(lean_features().reshape(-1), s_star, config, desired)

    def core() -> None:
        L_pinv @ (s - s_star)

    def empty() -> None:
        pass

    if not np.allclose(lean_features().reshape(-1), s, rtol=0, atol=1e-12):
        raise RuntimeError("bench_control: the lean feature path disagrees with PluckerLine.transformed")
    med, p90 = _stats_us(_time_calls(step, repeats))
    fmed, fp90 = _stats_us(_time_calls(full, repeats))
    lmed, lp90 = _stats_us(_time_calls(lean, repeats))
    cmed, cp90 = _stats_us(_time_calls(core, repeats))
    omed, _ = _stats_us(_time_calls(empty, repeats))
    return {
        "scenario": BENCH_SCENARIO,
        "lines": len(lines_o),
        "repeats": repeats,
        "ibvs_step_median_us": med,
        "ibvs_step_p90_us": p90,
        "full_step_median_us": fmed,
        "full_step_p90_us": fp90,
        "full_step_lean_median_us": lmed,
        "full_step_lean_p90_us": lp90,
        "core_matvec_median_us": cmed,
        "core_matvec_p90_us": cp90,
        "timer_overhead_us": omed,
    }


def bench_study(runs: int = 2000, steps: int = 500, workers: int = 1, seed: int = 0) -> dict:
    """Throughput of the batched study on ``arm-eye-in-hand`` with moderate errors.

    Returns run-steps per second and the time extrapolated to 10,000 runs of 500 steps (linear in
    runs x steps, which holds once chunks are full).
    """
    from catavs.study import DEFAULT_CHUNK, run_convergence_study

    sc = load_scenario(BENCH_SCENARIO)
    kwargs = dict(max_scale=2.0, focal_error=0.05, center_error_px=5.0, direction_error=0.05, h_error=0.1)
    run_convergence_study(sc, min(runs, 64), seed, steps=5, **kwargs)  # warm-up
    t0 = time.perf_counter()
    result = run_convergence_study(sc, runs, seed, steps=steps, workers=workers, **kwargs)
    elapsed = time.perf_counter() - t0
    rate = runs * steps / elapsed
    return {
        "scenario": BENCH_SCENARIO,
        "runs": int(runs),
        "steps": int(steps),
        "chunk": DEFAULT_CHUNK,
        "workers": int(workers),
        "cpu_count": os.cpu_count(),
        "seconds": elapsed,
        "run_steps_per_s": rate,
        "extrapolated_10000x500_s": 10000 * 500 / rate,
        "converged_fraction": float(np.mean(result.converged)),
    }


__all__ = ["bench_control", "bench_study"]
