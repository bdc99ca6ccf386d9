"""Write a simulation run to MCAP: the scenario once, then per step the true pose, the features
(s, s*, error), the command (commanded and applied) and the robot state; with ``view`` (default)
also what a viewer needs (:mod:`catavs.view.scene`): the camera calibration once, and per step the
transforms of every frame (``catavs/<robot>/view/tf``) and, every few steps, the 3-D scene
(``view/scene``: the lines, the trajectory, the desired pose). No image is written, so no image
annotations either.

Log and publish times are integer nanoseconds: the wall-clock time of the start of the writing
(``start_ns``, UNIX time; metadata ``start_ns``) plus the simulation time of the step, so Foxglove
shows when the run was made. Message ``timestamp`` fields stay simulation time from 0.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from catavs import __version__
from catavs.depth import depth_topic
from catavs.pipeline.pioneer import camera_pose_world
from catavs.recording import RunRecorder, sim_topics
from catavs.runner.arm import ArmRunResult
from catavs.runner.pioneer import PioneerRunResult
from catavs.runner.robots import robot_of
from catavs.scenario import scenario_to_json
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    DepthEstimateMessage,
    FeaturesMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
    ScenarioMessage,
    Timestamp,
)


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


def _write_arm(rec: _Offset, topics, r: ArmRunResult) -> None:
    eye_in_hand = r.scenario.configuration == "eye-in-hand"
    frame = "camera" if eye_in_hand else "base"
    dt = r.scenario.control.dt_s
    for i in range(r.t_s.size):
        t_ns = _ns(i * dt)
        rec.write(topics.features, _features(i, t_ns, r.s[i], r.s_star, getattr(r, "feature_set", "paper")), t_ns)
        if getattr(r, "h_hat", None) is not None:
            h_true = r.h_true[i] if getattr(r, "h_true", None) is not None else r.scenario.line_height_m
            rec.write(depth_topic(robot_of(r.scenario)),
                      _depth(i, t_ns, r.h_hat[i], r.h_sigma[i], h_true), t_ns)
        c, a = r.twist_commanded[i], r.twist_applied[i]
        rec.write(topics.command, ArmCommandMessage(
            timestamp=Timestamp.from_ns(t_ns), step=i, frame=frame,
            v_x=c[0], v_y=c[1], v_z=c[2], w_x=c[3], w_y=c[4], w_z=c[5],
            applied_v_x=a[0], applied_v_y=a[1], applied_v_z=a[2],
            applied_w_x=a[3], applied_w_y=a[4], applied_w_z=a[5],
            gain=float(r.gain[i]), saturated=bool(r.saturated[i]), rank=int(r.rank_steps[i]),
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
        rec.write(topics.features, _features(i, t_ns, r.s[i], r.s_star, getattr(r, "feature_set", "paper")), t_ns)
        if getattr(r, "h_hat", None) is not None:
            h_true = r.h_true[i] if getattr(r, "h_true", None) is not None else r.scenario.line_height_m
            rec.write(depth_topic(robot_of(r.scenario)),
                      _depth(i, t_ns, r.h_hat[i], r.h_sigma[i], h_true), t_ns)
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
