"""Each robot's part of a run file (:mod:`catavs.recording.runs`): the messages of its steps
written from a run's result, its result read back from a recording, and the final error of a
real-time run (:func:`catavs.runtime.realtime.realtime_summary`). The robot's registry entry
(:mod:`catavs.runner.robots`) names these functions (``write_steps``, ``read_result``,
``final_errors``); what every robot records alike stays in :mod:`catavs.recording.runs`.
"""

from __future__ import annotations

import numpy as np

from catavs.control.pioneer import predicted_steady_state_lateral_error
from catavs.errors import RecordingError
from catavs.geometry import pose_error
from catavs.pipeline.arm import arm_task
from catavs.pipeline.pioneer import camera_pose_world
from catavs.recording.topics import pipeline_keys
from catavs.runner.arm import ArmRunResult
from catavs.runner.pioneer import PioneerRunResult
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    DepthEstimateMessage,
    FeaturesMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
    Timestamp,
)

__all__ = ["arm_final_errors", "pioneer_final_errors", "read_arm_result", "read_pioneer_result",
           "write_arm_steps", "write_pioneer_steps"]


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _features(step: int, t_ns: int, s: np.ndarray, s_star: np.ndarray, feature_set: str = "paper") -> FeaturesMessage:
    if feature_set in ("sphere", "invariant"):  # both servo on the normals: recorded as the sphere layout
        from catavs.feature_sets import sphere_error

        err = sphere_error(s.reshape(-1, 3), s_star.reshape(-1, 3)).reshape(-1)
        return FeaturesMessage(
            timestamp=Timestamp.from_ns(t_ns), step=step, s=s.tolist(), s_star=s_star.tolist(),
            error=err.tolist(), error_norm=float(np.linalg.norm(err)), valid=[True] * (s.size // 3),
            feature_set="sphere")
    err = s - s_star
    return FeaturesMessage(
        timestamp=Timestamp.from_ns(t_ns), step=step, s=s.tolist(), s_star=s_star.tolist(),
        error=err.tolist(), error_norm=float(np.linalg.norm(err)), valid=[True] * (s.size // 2))


def _depth(step: int, t_ns: int, h_hat, h_sigma, h_true=()) -> DepthEstimateMessage:
    return DepthEstimateMessage(timestamp=Timestamp.from_ns(t_ns), step=step,
                                h_hat_m=[float(v) for v in np.atleast_1d(h_hat)],
                                h_sigma_m=[float(v) for v in np.atleast_1d(h_sigma)],
                                h_true_m=[float(v) for v in np.atleast_1d(h_true)])


def _write_features(rec, topics, r: ArmRunResult | PioneerRunResult, i: int, t_ns: int) -> None:
    """Step ``i``'s features and, when the run estimated the depth, its depth estimate."""
    rec.write(topics.features, _features(i, t_ns, r.s[i], r.s_star, getattr(r, "feature_set", "paper")), t_ns)
    if getattr(r, "h_hat", None) is not None:
        h_true = r.h_true[i] if getattr(r, "h_true", None) is not None else r.scenario.line_height_m
        rec.write(pipeline_keys(r.scenario.kind).depth,  # the robot's key space is its scenario's kind
                  _depth(i, t_ns, r.h_hat[i], r.h_sigma[i], h_true), t_ns)


def write_arm_steps(rec, topics, r: ArmRunResult) -> None:
    """The arm's steps of run ``r`` into ``rec`` (``write(topic, message, t_ns)``): features (and
    depth), the command (commanded and applied), the moving frame's true pose, the joints."""
    eye_in_hand = r.scenario.configuration == "eye-in-hand"
    frame = "camera" if eye_in_hand else "base"
    dt = r.scenario.control.dt_s
    for i in range(r.t_s.size):
        t_ns = _ns(i * dt)
        _write_features(rec, topics, r, i, t_ns)
        c, a = r.twist_commanded[i], r.twist_applied[i]
        rec.write(topics.command, ArmCommandMessage.from_twist(
            c, a, timestamp=Timestamp.from_ns(t_ns), step=i, frame=frame, gain=float(r.gain[i]),
            saturated=bool(r.saturated[i]), rank=int(r.rank_steps[i]),
            condition_number=float(r.condition_steps[i]) if np.isfinite(r.condition_steps[i]) else None), t_ns)
        T = r.T_world_camera[i] if eye_in_hand else r.T_world_target[i]
        rec.write(topics.pose, PoseInFrame.from_matrix(T, "world", t_ns), t_ns)
        if r.joints_rad is not None:
            qd = (r.joints_rad[i + 1] - r.joints_rad[i]) / dt
            rec.write(topics.state, ArmStateMessage(
                timestamp=Timestamp.from_ns(t_ns), step=i, joint_positions=r.joints_rad[i].tolist(),
                joint_velocities=qd.tolist(), translation_error_m=float(r.translation_error_m[i]),
                rotation_error_deg=float(r.rotation_error_deg[i])), t_ns)


def write_pioneer_steps(rec, topics, r: PioneerRunResult) -> None:
    """The Pioneer's steps of run ``r`` into ``rec`` (``write(topic, message, t_ns)``): features
    (and depth), the command (commanded and applied), the camera's true pose, the state."""
    dt = r.scenario.control.dt_s
    dist = np.concatenate([[0.0], np.cumsum(np.abs(r.v_applied) * dt)])
    for i in range(r.t_s.size):
        t_ns = _ns(i * dt)
        _write_features(rec, topics, r, i, t_ns)
        rec.write(topics.command, PioneerCommandMessage(
            timestamp=Timestamp.from_ns(t_ns), step=i, v=float(r.v_cmd[i]), omega=float(r.omega_cmd[i]),
            applied_v=float(r.v_applied[i]), applied_omega=float(r.omega_applied[i]),
            y_hat=float(r.y_hat[i]), theta_hat=float(r.theta_hat[i]),
            lateral_error=float(r.lateral_error_hat[i]), stage=int(r.stage[i]),
            status="follow" if r.stage[i] == 2 else "align"), t_ns)
        x, y, th = r.state[i]
        rec.write(topics.pose, PoseInFrame.from_matrix(camera_pose_world(r.state[i]), "world", t_ns), t_ns)
        rec.write(topics.state, PioneerStateMessage(
            timestamp=Timestamp.from_ns(t_ns), step=i, x=float(x), y=float(y), theta=float(th),
            distance_travelled=float(dist[i])), t_ns)


def _by_step(messages: list, cls) -> dict[int, object]:
    return {m.step: m for m in messages if isinstance(m, cls)}


def read_arm_result(sc, seed, msgs, keys, end, S, s_star, T, losses) -> ArmRunResult:
    """The arm's result of a recorded run (:func:`catavs.recording.runs.result_from_recording`
    read what is common: the end, the features, the poses ``T``); here the commands and joints."""
    task = arm_task(sc)
    cmds = _by_step(msgs.get(keys.command, []), ArmCommandMessage)
    n = end.steps
    C = [cmds[i] for i in range(n)]
    tw = np.array([c.twist_vw() for c in C]).reshape(n, 6)
    ap = np.array([c.applied_twist_vw() for c in C], dtype=float).reshape(n, 6)
    desired_T = task.T_w_moving_star
    te, re = pose_error(T, np.broadcast_to(desired_T, T.shape))
    states = _by_step(msgs.get(keys.state, []), ArmStateMessage)
    joints = None
    if states:
        q = np.array([states[i].joint_positions for i in range(n)])
        last = states[n - 1] if n else None
        final = q[-1] + np.array(last.joint_velocities) * sc.control.dt_s if n else np.zeros(6)
        joints = np.vstack([q, final]) if n else final[None]
    rank, condition = _desired_model_figures(C)
    fixed = np.broadcast_to(desired_T, T.shape)  # the frame that does not move sits at its desired pose
    return ArmRunResult(
        scenario=sc, feature_mode="image", seed=seed, t_s=np.arange(1, n + 1) * sc.control.dt_s, s=S,
        s_star=s_star, twist_commanded=tw, twist_applied=ap, gain=np.array([c.gain for c in C]),
        saturated=np.array([c.saturated for c in C], dtype=bool),
        T_world_camera=T if task.eye_in_hand else np.array(fixed),
        T_world_target=np.array(fixed) if task.eye_in_hand else T,
        translation_error_m=te, rotation_error_deg=re, joints_rad=joints, lines_target=task.lines_o,
        T_world_camera_desired=task.T_w_c_star, T_world_target_desired=task.T_w_o_star,
        rank=rank, condition_number=condition,
        rank_steps=np.array([c.rank for c in C], dtype=int),
        condition_steps=np.array([c.condition_number if c.condition_number is not None else np.inf for c in C]),
        converged=end.converged, status=end.status, tracking_losses=losses,
        limits_hit={"velocity": end.velocity_limited_steps, "position": end.position_limited_steps,
                    "near_singular": end.near_singular_steps},
    )


def read_pioneer_result(sc, seed, msgs, keys, end, S, s_star, T, losses) -> PioneerRunResult:
    """The Pioneer's result of a recorded run (as :func:`read_arm_result`): commands and states."""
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


def _desired_model_figures(commands: list[ArmCommandMessage]) -> tuple[int, float]:
    """Rank and condition number of L_hat at the desired pose: those of the first servo command
    (a hold command carries rank 0); ``(0, inf)`` when the run never servoed."""
    for c in commands:
        if not c.hold:
            return c.rank, (c.condition_number if c.condition_number is not None else float("inf"))
    return 0, float("inf")


def arm_final_errors(sc, by_topic: dict[str, list], keys, path) -> dict:
    """A real-time arm run's final error: translation m and rotation deg of the moving frame (its
    last true pose, ``sim/pose``) from its desired pose. ``by_topic``: topic -> message dicts."""
    poses = by_topic.get(keys.pose, [])
    if not poses:
        raise RecordingError(f"{path}: no {keys.pose} message")
    T = PoseInFrame.model_validate(poses[-1]).to_matrix()
    te, re = pose_error(T[None], arm_task(sc).T_w_moving_star[None])
    return {"final_translation_error_m": float(te[0]), "final_rotation_error_deg": float(re[0])}


def pioneer_final_errors(sc, by_topic: dict[str, list], keys, path) -> dict:
    """A real-time Pioneer run's final error: y - y* (m) and theta (rad) of its last state
    (``sim/state``), and the distance it travelled."""
    states = by_topic.get(keys.state, [])
    if not states:
        raise RecordingError(f"{path}: no {keys.state} message")
    last = states[-1]
    return {"final_lateral_error_m": float(last["y"] - sc.target.y_star_m),
            "final_angular_error_rad": float(last["theta"]), "distance_travelled_m": float(last["distance_travelled"])}
