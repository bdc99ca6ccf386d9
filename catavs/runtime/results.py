"""A run's result read back from its recording (the distributed pipeline's, through the recorder):
the same :class:`~catavs.runner.arm.ArmRunResult` / :class:`~catavs.runner.pioneer.PioneerRunResult`
an in-process run returns, so the same summary and report plots come out of both.

Read: the scenario, the controller's features (run phase), the executed commands, the true poses
and states, and the simulator's RunEnd. Derived as in process: pose errors from the poses; the
rank and condition number of L_hat at the desired pose from the same model (s*, the run's model
stream); tracking losses = invalid line-frames of the run.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter

from catavs.control.pioneer import predicted_steady_state_lateral_error
from catavs.errors import RecordingError
from catavs.geometry import pose_error
from catavs.pipeline.arm import ArmController, arm_task, camera_from_base
from catavs.pipeline.streams import model_rng
from catavs.runner.arm import ArmRunResult
from catavs.runner.pioneer import PioneerRunResult
from catavs.runner.robots import robot_of
from catavs.scenario import Scenario
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    FeaturesMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
    RunEnd,
    ScenarioMessage,
)

from .keys import pipeline_keys

__all__ = ["result_from_recording"]


def _by_step(messages: list, cls) -> dict[int, object]:
    return {m.step: m for m in messages if isinstance(m, cls)}


def result_from_recording(path: str | Path) -> ArmRunResult | PioneerRunResult:
    """The result of the run recorded in ``path``; RecordingError when it holds no finished run."""
    from .replay import recorded_messages

    msgs: dict[str, list] = {}
    bad: Counter = Counter()  # damaged messages are skipped and counted, not fatal to the file
    for topic, _, message in recorded_messages(path, bad=bad):
        if message is not None:
            msgs.setdefault(topic, []).append(message)
    if bad:
        import logging

        logging.getLogger(__name__).warning("%s: %d damaged messages skipped (%s)", path, sum(bad.values()),
                                            ", ".join(f"{k} {v}" for k, v in sorted(bad.items())))
    scen = [m for ms in msgs.values() for m in ms if isinstance(m, ScenarioMessage)]
    if not scen:
        raise RecordingError(f"{path}: no scenario message: not a run recording")
    sc = TypeAdapter(Scenario).validate_json(scen[0].scenario_json)
    keys = pipeline_keys(robot_of(sc))
    ends = [m for m in msgs.get(keys.end, []) if isinstance(m, RunEnd)]
    if not ends:
        raise RecordingError(f"{path}: the run did not end (no {keys.end} message)")
    end = ends[-1]
    feats = {m.step: m for m in msgs.get(keys.controller_features, [])
             if isinstance(m, FeaturesMessage) and m.phase == "run"}
    steps = range(end.steps)
    missing = [i for i in steps if i not in feats]
    if missing:
        raise RecordingError(f"{path}: features of steps {missing[:5]} missing from the recording")
    S = np.array([feats[i].s for i in steps]).reshape(end.steps, -1)
    s_star = np.array(next(iter(feats.values())).s_star) if feats else np.zeros(0)
    losses = sum(int(not v) for m in feats.values() for v in m.valid)
    poses = [m for m in msgs.get(keys.pose, []) if isinstance(m, PoseInFrame)]
    T = np.array([m.to_matrix() for m in poses])
    read = {"arm": _arm, "pioneer": _pioneer}[robot_of(sc)]
    return read(sc, scen[0].seed, msgs, keys, end, S, s_star, T, losses)


def _arm(sc, seed, msgs, keys, end, S, s_star, T, losses) -> ArmRunResult:
    task = arm_task(sc)
    cmds = _by_step(msgs.get(keys.command, []), ArmCommandMessage)
    n = end.steps
    C = [cmds[i] for i in range(n)]
    tw = np.array([[c.v_x, c.v_y, c.v_z, c.w_x, c.w_y, c.w_z] for c in C]).reshape(n, 6)
    ap = np.array([[c.applied_v_x, c.applied_v_y, c.applied_v_z, c.applied_w_x, c.applied_w_y, c.applied_w_z]
                   for c in C], dtype=float).reshape(n, 6)
    desired_T = task.T_w_c_star if task.eye_in_hand else task.T_w_o_star
    te, re = pose_error(T, np.broadcast_to(desired_T, T.shape))
    states = _by_step(msgs.get(keys.state, []), ArmStateMessage)
    joints = None
    if states:
        q = np.array([states[i].joint_positions for i in range(n)])
        last = states[n - 1] if n else None
        final = q[-1] + np.array(last.joint_velocities) * sc.control.dt_s if n else np.zeros(6)
        joints = np.vstack([q, final]) if n else final[None]
    model = ArmController(task, s_star, camera_from_base(task), model_rng(seed), "image").desired
    fixed = np.broadcast_to(desired_T, T.shape)  # the frame that does not move sits at its desired pose
    return ArmRunResult(
        scenario=sc, feature_mode="image", seed=seed, t_s=np.arange(1, n + 1) * sc.control.dt_s, s=S,
        s_star=s_star, twist_commanded=tw, twist_applied=ap, gain=np.array([c.gain for c in C]),
        saturated=np.array([c.saturated for c in C], dtype=bool),
        T_world_camera=T if task.eye_in_hand else np.array(fixed),
        T_world_target=np.array(fixed) if task.eye_in_hand else T,
        translation_error_m=te, rotation_error_deg=re, joints_rad=joints, lines_target=task.lines_o,
        T_world_camera_desired=task.T_w_c_star, T_world_target_desired=task.T_w_o_star,
        rank=model.rank, condition_number=model.condition_number,
        rank_steps=np.array([c.rank for c in C], dtype=int),
        condition_steps=np.array([c.condition_number if c.condition_number is not None else np.inf for c in C]),
        converged=end.converged, status=end.status, tracking_losses=losses,
        limits_hit={"velocity": end.velocity_limited_steps, "position": end.position_limited_steps,
                    "near_singular": end.near_singular_steps},
    )


def _pioneer(sc, seed, msgs, keys, end, S, s_star, T, losses) -> PioneerRunResult:
    cmds = _by_step(msgs.get(keys.command, []), PioneerCommandMessage)
    states = _by_step(msgs.get(keys.state, []), PioneerStateMessage)
    n = end.steps
    C = [cmds[i] for i in range(n)]
    st = [[states[i].x, states[i].y, states[i].theta] for i in range(n)]
    Tf = T[-1]
    st.append([Tf[0, 3], Tf[1, 3], float(np.arctan2(Tf[1, 0], Tf[0, 0]))])
    pred = float(predicted_steady_state_lateral_error(sc.target.y_star_m, sc.line_height_m, sc.control.h_hat_m,
                                                      sc.target.kind))
    f = np.array
    return PioneerRunResult(
        scenario=sc, feature_mode="image", seed=seed, t_s=np.arange(1, n + 1) * sc.control.dt_s, state=f(st),
        s=S.reshape(n, 2), s_star=s_star, y_hat=f([c.y_hat for c in C]), theta_hat=f([c.theta_hat for c in C]),
        v_cmd=f([c.v for c in C]), omega_cmd=f([c.omega for c in C]), v_applied=f([c.applied_v for c in C], float),
        omega_applied=f([c.applied_omega for c in C], float), stage=f([c.stage for c in C], int),
        wheel_limited=f([c.applied_v != c.v or c.applied_omega != c.omega for c in C], bool),
        lateral_error_hat=f([c.lateral_error for c in C]), y_star=sc.target.y_star_m,
        predicted_steady_state_error_m=pred, converged=end.converged, status=end.status, tracking_losses=losses,
    )
