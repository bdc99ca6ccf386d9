"""catavs.pipeline.planned.PlannedLaw on one run: with an exact model, a measurement on the
reference gives exactly the planned twist (the feedforward), eye-in-hand and eye-to-hand (eq. (21)
turns it into the target's twist in the base frame), and the degenerate branches."""

from __future__ import annotations

import numpy as np
import pytest

from catavs import planning
from catavs.control.gains import ConstantGain
from catavs.control.ibvs import IBVSConfig, InteractionModel
from catavs.errors import DegenerateConfigurationError
from catavs.features import features_from_normal
from catavs.geometry import pose, pose_inverse, so3_exp, twist_transform
from catavs.pipeline.planned import PlannedLaw


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _lines(rng, k=4):
    """k lines in the desired camera frame: normals with n_z > 0.3, directions orthogonal to
    them, h in [0.5, 1.5] m (the Plucker pair (u, m = h n))."""
    n = _unit(rng.normal(size=(k, 3)) * np.array([1.0, 1.0, 0.3]) + np.array([0.0, 0.0, 1.0]))
    n = np.where(n[:, 2:] < 0.3, _unit(n + np.array([0.0, 0.0, 1.0])), n)
    u = _unit(np.cross(n, rng.normal(size=(k, 3))))
    return n, u, rng.uniform(0.5, 1.5, k)


@pytest.mark.parametrize("sphere", [True, False])
@pytest.mark.parametrize("eye_to_hand", [False, True])
def test_on_the_reference_the_command_is_the_planned_twist(sphere, eye_to_hand):
    rng = np.random.default_rng(5 + sphere + 2 * eye_to_hand)
    checked = 0
    for _ in range(20):
        n, u, h = _lines(rng)
        s_star = n if sphere else features_from_normal(n)[0]
        T_c_b = pose(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3)) if eye_to_hand else None
        law = PlannedLaw(s_star, u, h, n, u, sphere, T_c_b, 0.04, 0.5, 1.0)
        T0 = pose(so3_exp(rng.normal(size=3) * 0.3), rng.normal(size=3) * 0.2)  # camera in the goal frame
        T_c_o_star = pose(np.eye(3), np.zeros(3))
        n0, _, _ = planning.lines_in_camera(T0[None], law.u_m, law.m_m)
        law.start(0, pose_inverse(T0), T_c_o_star, n0[0] if sphere else np.where(n0[0, :, 2:] < 0, -n0[0], n0[0]))
        step = int(0.4 * law.duration_s / 0.04)
        n_ref, _, _, _, tw = planning.reference_normals(T0[None], law.u_m, law.m_m, step * 0.04, law.plan[1])
        if np.any(np.abs(n_ref[0, :, 2]) < 0.05):
            continue  # (paper: near its singularity)
        s_meas = n_ref[0] if sphere else n_ref[0, :, :2] / n_ref[0, :, 2:]
        cmd = law.command(step, s_meas, IBVSConfig(ConstantGain(0.5), InteractionModel.PLANNED, np.inf, np.inf))
        np.testing.assert_allclose(cmd.error, 0.0, atol=1e-12)
        camera_twist = cmd.twist_vw if T_c_b is None else -twist_transform(T_c_b) @ cmd.twist_vw
        np.testing.assert_allclose(camera_twist, tw[0], atol=1e-9 * max(1.0, np.abs(tw).max()))
        assert np.linalg.norm(tw) > 1e-3
        checked += 1
    assert checked >= 10


def test_paper_reference_reaching_the_mirror_axis_stops_the_run():
    """Degenerate branch: the paper set's reference with |n_z| < 1e-3 (undefined s): a
    DegenerateConfigurationError (the controller stops the run with its sentence)."""
    n = _unit(np.array([[0.0, 0.1, 1.0], [1.0, 0.0, 0.2], [0.0, 1.0, 0.3], [0.5, 0.5, 1.0]]))
    u = _unit(np.cross(n, np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, -1.0, 0]])))
    h = np.ones(4)
    law = PlannedLaw(features_from_normal(n)[0], u, h, n, u, False, None, 0.04, 0.5, 1.0)
    # start the camera turned so that line 0's normal has n_z = 0 at the start
    T0 = pose(so3_exp(np.array([np.pi / 2 - np.arctan2(0.1, 1.0), 0.0, 0.0])), np.zeros(3))
    n0, _, _ = planning.lines_in_camera(T0[None], law.u_m, law.m_m)
    assert abs(n0[0, 0, 2]) < 1e-3
    law.start(0, pose_inverse(T0), np.eye(4), np.where(n0[0, :, 2:] < 0, -n0[0], n0[0]))
    with pytest.raises(DegenerateConfigurationError, match="mirror axis"):
        law.command(0, np.zeros((4, 2)), IBVSConfig(ConstantGain(0.5), InteractionModel.PLANNED))


def test_command_before_start_and_zero_length_path():
    n = _unit(np.array([[0.0, 0.1, 1.0], [1.0, 0.0, 0.2], [0.0, 1.0, 0.3], [0.5, 0.5, 1.0]]))
    u = _unit(np.cross(n, np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, -1.0, 0]])))
    law = PlannedLaw(n, u, np.ones(4), n, u, True, None, 0.04, 0.5, 1.0)
    cfg = IBVSConfig(ConstantGain(0.5), InteractionModel.PLANNED)
    with pytest.raises(RuntimeError):
        law.command(0, n, cfg)
    assert not law.past_end(0) and np.isnan(law.duration_s)
    law.start(3, np.eye(4), np.eye(4), n)  # at the goal: D = 0, the reference is s* at once
    assert law.duration_s == 0.0 and law.past_end(3)
    cmd = law.command(3, n, cfg)
    np.testing.assert_allclose(cmd.twist_vw, 0.0, atol=1e-15)
