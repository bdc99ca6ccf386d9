"""Run files: a run written to MCAP, and a run's result read back from its recording.

:func:`write_run` writes a simulation run: the scenario once, then per step the true pose, the features
(s, s*, error), the command (commanded and applied) and the robot state; with ``view`` (default)
also what a viewer needs (:mod:`catavs.view.scene`): the camera calibration once, and per step the
transforms of every frame (``catavs/<robot>/view/tf``) and, every few steps, the 3-D scene
(``view/scene``: the lines, the trajectory, the desired pose). No image is written, so no image
annotations either.

Log and publish times are integer nanoseconds: the wall-clock time of the start of the writing
(``start_ns``, UNIX time; metadata ``start_ns``) plus the simulation time of the step, so Foxglove
shows when the run was made. Message ``timestamp`` fields stay simulation time from 0.

:func:`result_from_recording` reads the result of a run of the distributed pipeline (through the
recorder) back: the same :class:`~catavs.runner.arm.ArmRunResult` /
:class:`~catavs.runner.pioneer.PioneerRunResult` an in-process run returns, so the same summary and
report plots come out of both. Read: the scenario, the controller's features (run phase), the
executed commands (their rank and condition number too), the true poses and states, and the
simulator's RunEnd. Derived as in process: pose errors from the poses; tracking losses = invalid
line-frames of the run. The rank and condition number of L_hat at the desired pose are those the
servo commands carry: the controller service servos with the desired pose's model (interaction
"desired", the only one it accepts), so each servo command carries exactly that model's figures.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter

from catavs import __version__
from catavs.control.pioneer import predicted_steady_state_lateral_error
from catavs.errors import RecordingError
from catavs.geometry import pose_error
from catavs.pipeline.arm import arm_task
from catavs.pipeline.pioneer import camera_pose_world
from catavs.runner.arm import ArmRunResult
from catavs.runner.pioneer import PioneerRunResult
from catavs.runner.robots import robot_of
from catavs.scenario import Scenario, scenario_to_json
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    DepthEstimateMessage,
    FeaturesMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
    RunEnd,
    ScenarioMessage,
    Timestamp,
)

from .topics import pipeline_keys, sim_topics
from .typed import RunRecorder, recorded_messages

__all__ = ["result_from_recording", "write_run"]

log = logging.getLogger(__name__)


class _Offset:
    """A :class:`RunRecorder` whose log times are ``start_ns`` + the simulation time given, and
    which, with a scene builder, writes what the builder derives from each message too."""

    def __init__(self, rec: RunRecorder, start_ns: int, builder=None) -> None:
        self._rec, self._start_ns, self._builder = rec, start_ns, builder

    def write(self, topic: str, message, t_ns: int) -> None:
        log_ns = self._start_ns + t_ns
        self._rec.write(topic, message, log_ns)
        if self._builder is not None and topic.split("/", 2)[2] in ("sim/scenario", "sim/pose", "sim/state"):
            for derived_topic, derived in self._builder.feed(topic.split("/", 2)[2], message):
                self._rec.write(derived_topic, derived, log_ns)

    @property
    def counts(self) -> dict[str, int]:
        return self._rec.counts


def write_run(result: ArmRunResult | PioneerRunResult, path: str | Path, *, start_ns: int | None = None,
              view: bool = True) -> dict[str, int]:
    """Record a run into ``path``; returns the message count per topic. ``start_ns``: the UNIX time
    of the run's start (default: now); ``view``: also the viewer's transforms, scene, calibration."""
    robot = robot_of(result.scenario)
    topics = sim_topics(robot)
    start_ns = time.time_ns() if start_ns is None else int(start_ns)
    builder = None
    if view:
        from catavs.view.scene import SceneBuilder

        builder = SceneBuilder(robot)
    with RunRecorder(path, created_by="catavs sim", metadata={"scenario": result.scenario.name,
                                                               "start_ns": str(start_ns)}) as raw:
        rec = _Offset(raw, start_ns, builder)
        rec.write(topics.scenario, ScenarioMessage(
            scenario_json=scenario_to_json(result.scenario), name=result.scenario.name,
            catavs_version=__version__, seed=result.seed, feature_mode=result.feature_mode), 0)
        if builder is not None and builder.has_camera:
            raw.write(builder.topics.calibration, builder.calibration(Timestamp(sec=0, nsec=0)), start_ns)
        if robot == "arm":
            _write_arm(rec, topics, result)
        else:
            _write_pioneer(rec, topics, result)
        return rec.counts


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _features(step: int, t_ns: int, s: np.ndarray, s_star: np.ndarray, feature_set: str = "paper") -> FeaturesMessage:
    if feature_set == "sphere":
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


def _write_features(rec: _Offset, topics, r: ArmRunResult | PioneerRunResult, i: int, t_ns: int) -> None:
    """Step ``i``'s features and, when the run estimated the depth, its depth estimate."""
    rec.write(topics.features, _features(i, t_ns, r.s[i], r.s_star, getattr(r, "feature_set", "paper")), t_ns)
    if getattr(r, "h_hat", None) is not None:
        h_true = r.h_true[i] if getattr(r, "h_true", None) is not None else r.scenario.line_height_m
        robot = robot_of(r.scenario)
        rec.write(pipeline_keys(robot).depth, _depth(i, t_ns, r.h_hat[i], r.h_sigma[i], h_true), t_ns)


def _write_arm(rec: _Offset, topics, r: ArmRunResult) -> None:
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


def _write_pioneer(rec: _Offset, topics, r: PioneerRunResult) -> None:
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


def result_from_recording(path: str | Path) -> ArmRunResult | PioneerRunResult:
    """The result of the run recorded in ``path``; RecordingError when it holds no finished run."""
    msgs: dict[str, list] = {}
    bad: Counter = Counter()  # damaged messages are skipped and counted, not fatal to the file
    for topic, _, message in recorded_messages(path, bad=bad):
        if message is not None:
            msgs.setdefault(topic, []).append(message)
    if bad:
        log.warning("%s: %d damaged messages skipped (%s)", path, sum(bad.values()),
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
    tw = np.array([c.twist_vw() for c in C]).reshape(n, 6)
    ap = np.array([c.applied_twist_vw() for c in C], dtype=float).reshape(n, 6)
    desired_T = task.T_w_c_star if task.eye_in_hand else task.T_w_o_star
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


def _desired_model_figures(commands: list[ArmCommandMessage]) -> tuple[int, float]:
    """Rank and condition number of L_hat at the desired pose: those of the first servo command
    (a hold command carries rank 0); ``(0, inf)`` when the run never servoed."""
    for c in commands:
        if not c.hold:
            return c.rank, (c.condition_number if c.condition_number is not None else float("inf"))
    return 0, float("inf")
