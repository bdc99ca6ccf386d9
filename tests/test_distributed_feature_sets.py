"""controller-arm with the ``sphere`` feature set and the online depth estimates
(``interaction: estimated``): the features message carries the fitted normals, the controller
takes the current pose of the lines from ``sim/view``, publishes ``controller/depth``; a
distributed lock-step run equals the in-process ``catavs sim --features image`` run."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.depth import depth_topic
from catavs.recording.runs import result_from_recording
from catavs.recording.typed import recorded_messages
from catavs.runner import simulate
from catavs.scenario import load_scenario, scenario_to_json
from catavs.schemas import DepthEstimateMessage, FeatureEstimate, FeaturesMessage, Timestamp, View
from catavs.schemas.sim import pose_from_matrix
from catavs.services.controller import ArmControllerService, ControllerParams
from tests.distributed_runs import assert_same_run, run_services, scenario_file


def _estimate(step: int, n_k: np.ndarray, phase: str = "run", n_valid=None) -> FeatureEstimate:
    k = len(n_k)
    return FeatureEstimate(timestamp=Timestamp.from_ns(step), step=step, phase=phase, s=[0.0] * 2 * k,
                           valid=[False] * k, n=np.asarray(n_k, float).reshape(-1).tolist(),
                           n_valid=[True] * k if n_valid is None else list(n_valid))


def _view(step: int, T: np.ndarray) -> View:
    return View(timestamp=Timestamp.from_ns(step), step=step, phase="run", T_camera_scene=pose_from_matrix(T))


@pytest.mark.parametrize("base,control", [("arm-eye-to-hand", {"features": "sphere", "interaction": "estimated"}),
                                          ("arm-eye-to-hand", {"features": "invariant", "interaction": "mean"}),
                                          ("arm-eye-to-hand", {"features": "sphere", "interaction": "hybrid"}),
                                          ("arm-eye-in-hand", {"interaction": "estimated"}),
                                          ("arm-eye-in-hand", {"interaction": "mean"})])
def test_controller_service_steps_like_the_in_process_controller(tmp_path, base, control):
    """The controller-arm service fed the in-process run's features and views gives
    its commands and depth estimates (sampled mode); features that arrive before their view wait for it."""
    path = scenario_file(tmp_path, base, **control)
    sc = load_scenario(str(path))
    res = simulate(sc, "sampled")  # the service filters as the image and sampled modes do (sigma_n 1e-3)
    assert res.converged, res.status
    sphere = control.get("features") in ("sphere", "invariant")  # both servo on the normals
    spath = tmp_path / "sc.json"
    spath.write_text(scenario_to_json(sc))
    c = ArmControllerService(ControllerParams(scenario=str(spath)))
    assert (c.keys.view, View) in c.inputs
    estimated = control["interaction"] == "estimated"
    assert (depth_topic("arm") in c.outputs) == estimated
    k = len(c.task.lines_o)
    teach = _estimate(0, res.s_star.reshape(k, 3), "teach") if sphere else FeatureEstimate(
        timestamp=Timestamp.from_ns(0), step=0, phase="teach", s=res.s_star.tolist(), valid=[True] * k)
    c.handle("", teach)
    T_c_o = np.linalg.inv(res.T_world_camera) @ res.T_world_target  # (N + 1, 4, 4)
    twists, hs = [], []
    for i, s in enumerate(res.s):
        m = _estimate(i, -s.reshape(k, 3)) if sphere else FeatureEstimate(  # sign flipped: oriented again
            timestamp=Timestamp.from_ns(i), step=i, phase="run", s=s.tolist(), valid=[True] * k)
        if i % 2:  # features first: they wait for the view
            assert c.handle("", m) == []
            out = c.handle("", _view(i, T_c_o[i]))
        else:
            assert c.handle("", _view(i, T_c_o[i])) == []
            out = c.handle("", m)
        msgs = [o for _, o in out]
        (f,) = [o for o in msgs if isinstance(o, FeaturesMessage)]
        assert f.feature_set == ("sphere" if sphere else "paper")
        np.testing.assert_allclose(f.s, s, rtol=0, atol=1e-12)
        twists.append([o for o in msgs if hasattr(o, "twist_vw")][0].twist_vw())
        depth = [o for o in msgs if isinstance(o, DepthEstimateMessage)]
        assert len(depth) == int(estimated)
        if estimated:
            hs.append(depth[0].h_hat_m)
    np.testing.assert_allclose(twists, res.twist_commanded, rtol=0, atol=1e-9)
    if estimated:
        np.testing.assert_allclose(hs, res.h_hat, rtol=0, atol=1e-9)
        assert set(c.figures()) == {f"h_hat_m[{i}]" for i in range(k)} | {f"h_sigma_m[{i}]" for i in range(k)}


def test_controller_service_sphere_without_normals_drops_the_message(tmp_path):
    """A features message without the normals (an older features service) cannot feed the sphere
    set: the message is refused with a reason (the runtime drops and counts it)."""
    path = scenario_file(tmp_path, "arm-eye-to-hand", features="sphere")
    c = ArmControllerService(ControllerParams(scenario=str(path)))
    old = FeatureEstimate(timestamp=Timestamp.from_ns(0), step=0, phase="teach", s=[0.1, 0.2] * 4, valid=[True] * 4)
    with pytest.raises(ValueError, match="normals"):
        c.handle("", old)


def test_features_whose_view_never_comes_are_dropped_and_counted(tmp_path):
    """Real time: a run frame's features wait for its view; when the views have moved past it
    (its view was lost), the waiting features are dropped, counted and shown by catavs status."""
    path = scenario_file(tmp_path, "arm-eye-in-hand", interaction="mean")
    c = ArmControllerService(ControllerParams(scenario=str(path)))
    k = len(c.task.lines_o)
    s_star = np.tile([0.1, 0.2], k)
    c.handle("", FeatureEstimate(timestamp=Timestamp.from_ns(0), step=0, phase="teach", s=s_star.tolist(),
                                 valid=[True] * k))
    run = FeatureEstimate(timestamp=Timestamp.from_ns(3), step=3, phase="run", s=s_star.tolist(), valid=[True] * k)
    assert c.handle("", run) == []  # waits for the view of step 3
    assert c.features_without_view == 0
    assert c.handle("", _view(4, np.eye(4))) == []  # step 4's view: step 3's never came
    assert c.features_without_view == 1 and c.figures()["features_without_view"] == 1.0
    assert 3 not in c.waiting


def test_feature_estimate_normals_are_optional_and_sized():
    """Old messages (no n) still decode; n needs 3 values per line and n_valid one."""
    old = FeatureEstimate.model_validate_json(
        '{"timestamp": {"sec": 0, "nsec": 0}, "step": 0, "phase": "run", "s": [0.1, 0.2], "valid": [true]}')
    assert old.n == () and old.n_valid == ()
    with pytest.raises(ValueError, match="n needs 3"):
        FeatureEstimate(timestamp=Timestamp.from_ns(0), step=0, phase="run", s=[0.1, 0.2], valid=[True],
                        n=[0.0, 0.0], n_valid=[True])


@pytest.mark.slow
def test_distributed_sphere_estimated_equals_in_process(tmp_path):
    """arm-eye-to-hand with ``features: sphere`` and ``interaction: estimated`` through the
    services (camera, tracker, features, controller-arm, simulator, recorder): the same run as
    ``catavs sim --features image``, step for step, the depth estimates recorded."""
    path = scenario_file(tmp_path, "arm-eye-to-hand", features="sphere", interaction="estimated")
    run, rec = run_services(tmp_path, path)
    assert run.end is not None and run.end.converged, run.end
    dist = result_from_recording(rec)
    ref = simulate(load_scenario(str(path)), "image")
    assert_same_run(dist, ref, s_star=True)
    depth = {m.step: m for topic, _, m in recorded_messages(rec) if topic == depth_topic("arm")}
    assert sorted(depth) == list(range(ref.t_s.size))
    np.testing.assert_allclose([depth[i].h_hat_m for i in sorted(depth)], ref.h_hat, rtol=0, atol=1e-9)
    np.testing.assert_allclose([depth[i].h_sigma_m for i in sorted(depth)], ref.h_sigma, rtol=0, atol=1e-9)
    np.testing.assert_allclose([depth[i].h_true_m for i in sorted(depth)], ref.h_true, rtol=0, atol=1e-9)
    published, recorded = run.published(), run.recorded()
    assert published.get(depth_topic("arm")) == recorded.get(depth_topic("arm")) == ref.t_s.size
