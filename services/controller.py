"""controller-arm and controller-pioneer: features to velocity commands.

Per FeatureEstimate: in the "teach" phase the features are averaged (s* taught from the desired
image: ``s_star: taught``) -- or ignored with ``s_star: scenario`` (s* predicted by the exact
model at the desired pose); in the "run" phase the law of the robot gives the command. Published
in this order, same step: ``controller/features`` (s, s*, error), ``controller/command`` (when
there is one), ``controller/status`` (mode teach / servo / hold / stopped, error, gain, converged).

Losing a line (or a degenerate one) ends the run (``on_loss: stop``, as in ``catavs sim``), or
(``on_loss: hold``, deployments) publishes a zero command, mode "hold", and servoing resumes when
the lines are back. With ``feature_timeout_s``, features that stop coming for that long (a stalled
tracker, a cut link) get the same zero command once, mode "hold". ``s_star_file`` keeps a taught
s* on disk: a controller restarted in the middle of a run reads it back instead of stopping.

controller-arm runs every feature set and interaction model of ``catavs sim``: ``control.features:
sphere`` and ``invariant`` servo on the fitted unit normals the features message carries (``n``,
``n_valid``), s* taught from them as in one process (frames oriented like the first, averaged,
normalised; ``controller/features`` carries them in the sphere layout, error log_{n*}(n), for both;
the invariant set's own error, pair products and log, is the status's error); the models at the
current pose (``current``, ``mean``, ``estimated``, ``hybrid``) and the normal sets' first
orientation take the current pose of the lines from the simulator's ``sim/view`` of the same
step (as the in-process run takes the plant's pose): features that arrive before their view wait
for it. With ``interaction: estimated`` the online depth estimates (h-hat, sigma, and the true h
the view gives) are published on ``controller/depth`` each step. With ``control.pose_source:
lines`` the pose is estimated from the measured normals (:mod:`catavs.pose_lines`) and no
``sim/view`` is needed (a real robot); ``controller/depth`` then carries no true h. With
``pose_source: lines`` and ``interaction: estimated`` on a UR10, the depth filter takes the motion
the robot executed from its joint states (``sim/state``, the simulator's or the real-time driver's
``catavs.ArmState``: the joints at the start of step i and their velocities over it, so the joints
at its end): the features of step i wait for the state of step i - 1, as for their view; features
whose state never came are dropped and counted (``features_without_state``).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from catavs.control.pioneer import PioneerState, pioneer_control_step
from catavs.depth import StateDepthEstimator, depth_topic, horizontal_line_direction
from catavs.errors import ScenarioError
from catavs.feature_sets import NORMAL_SETS, sphere_error
from catavs.features import normal_from_features
from catavs.measurement import FeatureMeasurer, FeatureMode
from catavs.pipeline.arm import ArmController, arm_task, camera_from_base, needs_joint_states
from catavs.pipeline.pioneer import desired_view, pioneer_config, pioneer_target
from catavs.pipeline.scene import pioneer_line
from catavs.pipeline.streams import model_rng
from catavs.runtime.service import Service
from catavs.scenario import Scenario, cameras
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    ControllerStatus,
    DepthEstimateMessage,
    FeatureEstimate,
    FeaturesMessage,
    PioneerCommandMessage,
    View,
)
from catavs.schemas.sim import matrix_from_pose

from .common import ServiceParams

log = logging.getLogger(__name__)

__all__ = ["ArmControllerService", "ControllerParams", "PioneerControllerService"]


class ControllerParams(ServiceParams):
    s_star: Literal["taught", "scenario"] = Field("taught", description="s* from the teach frames, "
                                                  "or predicted by the exact model at the desired pose.")
    on_loss: Literal["stop", "hold"] = Field("stop", description="Lines lost: end the run, or hold (zero "
                                             "command) until they are back.")
    feature_timeout_s: float | None = Field(None, gt=0, description="hold: zero command when no features "
                                            "arrived for this long.")
    s_star_file: str | None = Field(None, description="Where a taught s* is kept (read back on a restart).")


class _Controller(Service):
    def __init__(self, params: ControllerParams, scenario: Scenario | None = None) -> None:
        self.params = params
        self.scenario, self.seed, self.keys = params.load(scenario)
        self.camera_true, self.camera_est = cameras(self.scenario)
        self.inputs = [(self.keys.estimate, FeatureEstimate)]
        self.outputs = [self.keys.controller_features, self.keys.controller_command, self.keys.controller_status]
        self._teach: list[np.ndarray] = []
        self._teach_ok = True
        self.s_star: np.ndarray | None = None
        self.stopped: str | None = None
        self._last: FeatureEstimate | None = None  # the last run-phase features (staleness)
        self._last_time = 0.0
        self._stale = False
        if params.feature_timeout_s is not None:
            self.tick_period_s = min(0.05, params.feature_timeout_s / 4)

    def _stored_s_star(self) -> np.ndarray | None:
        path = self.params.s_star_file
        if path is None or not Path(path).is_file():
            return None
        return np.array(json.loads(Path(path).read_text(encoding="utf-8"))["s_star"], float)

    def _store_s_star(self, s_star: np.ndarray) -> None:
        path = self.params.s_star_file
        if path is None or self.params.s_star != "taught":
            return
        tmp = f"{path}.tmp"
        Path(tmp).write_text(json.dumps({"s_star": s_star.reshape(-1).tolist()}), encoding="utf-8")
        os.replace(tmp, path)

    def predicted_s_star(self) -> np.ndarray:
        raise NotImplementedError

    def _status(self, m: FeatureEstimate, mode: str, error: float, gain: float, converged: bool, text: str):
        return (self.keys.controller_status, ControllerStatus(
            timestamp=m.timestamp, step=m.step, phase=m.phase, mode=mode, error_norm=error, gain=gain,
            converged=converged, status=text))

    def measured(self, m: FeatureEstimate) -> tuple[np.ndarray, np.ndarray]:
        """(features (k, d), valid (k,)) of a features message: s = (B3, B4) (k, 2) here."""
        return np.array(m.s, float).reshape(-1, 2), np.array(m.valid, bool)

    def teach_mean(self) -> np.ndarray:
        """s* (k, d) from the teach frames: their mean."""
        return np.mean(self._teach, axis=0)

    def handle(self, key: str, m: FeatureEstimate) -> list:
        s, valid = self.measured(m)
        if m.phase == "teach":
            if self.s_star is not None:  # the run started: s* is fixed (a forged or stray teach frame)
                raise ValueError(f"a teach frame (step {m.step}) after the run started: ignored")
            self._teach.append(s)
            self._teach_ok &= bool(valid.all())
            return [self._status(m, "teach", 0.0, 0.0, False, f"teaching s* ({len(self._teach)} frames)")]
        if self.stopped is not None:
            return [self._status(m, "stopped", 0.0, 0.0, False, self.stopped)]
        self._last, self._last_time, self._stale = m, time.monotonic(), False
        if self.s_star is None:
            try:
                self.s_star = self._start()
            except ScenarioError as err:
                self.stopped = str(err)
                return [self._status(m, "stopped", 0.0, 0.0, False, self.stopped)]
        return self.control(m, s, valid)

    def _start(self) -> np.ndarray:
        stored = self._stored_s_star() if not self._teach else None
        if self.params.s_star == "scenario":
            s_star = self.predicted_s_star()
        elif stored is not None:
            s_star = stored.reshape(len(self._last.valid), -1)
        elif not self._teach:
            raise ScenarioError("s* not taught: no teach frame arrived before the first run frame")
        elif not self._teach_ok:
            raise ScenarioError("lines not visible (or degenerate) at the desired pose: s* cannot be taught")
        else:
            s_star = self.teach_mean()
            self._store_s_star(s_star)
        self.build(s_star)
        return s_star.reshape(-1)

    def zero_command(self, m: FeatureEstimate):
        raise NotImplementedError

    def lost(self, m: FeatureEstimate, out: list, why: str) -> list:
        """Lines lost or degenerate: stop for good, or (hold) a zero command until they are back."""
        if self.params.on_loss == "stop":
            self.stopped = why
            return [*out, self._status(m, "stopped", 0.0, 0.0, False, why)]
        return [*out, self.zero_command(m), self._status(m, "hold", 0.0, 0.0, False, f"hold: {why}")]

    def tick(self) -> list:
        """hold: a zero command, once, when features stopped coming for ``feature_timeout_s``."""
        m, timeout = self._last, self.params.feature_timeout_s
        if m is None or self._stale or self.stopped is not None or self.s_star is None or timeout is None:
            return []
        age = time.monotonic() - self._last_time
        if age <= timeout:
            return []
        self._stale = True
        why = f"hold: no features for {age * 1000:.0f} ms (after step {m.step})"
        return [self.zero_command(m), self._status(m, "hold", 0.0, 0.0, False, why)]

    def build(self, s_star: np.ndarray) -> None:
        raise NotImplementedError

    def control(self, m: FeatureEstimate, s: np.ndarray, valid: np.ndarray) -> list:
        raise NotImplementedError

    def features_message(self, m: FeatureEstimate, s: np.ndarray, valid: np.ndarray):
        s_flat = s.reshape(-1)
        err = s_flat - self.s_star
        return (self.keys.controller_features, FeaturesMessage(
            timestamp=m.timestamp, step=m.step, s=s_flat.tolist(), s_star=self.s_star.tolist(), error=err.tolist(),
            error_norm=float(np.linalg.norm(err)), valid=valid.tolist(), phase=m.phase, covariance=m.covariance))


#: controller-arm keeps the views of this many steps (the real-time simulator's frames lag theirs).
VIEWS_KEPT = 50


class ArmControllerService(_Controller):
    """IBVS of a 6-DOF arm (eqs. 18-20): :class:`catavs.pipeline.arm.ArmController`, every feature
    set and interaction model (module doc)."""

    name = "controller-arm"

    def __init__(self, params: ControllerParams, scenario: Scenario | None = None) -> None:
        super().__init__(params, scenario)
        self.task = arm_task(self.scenario)
        self.controller: ArmController | None = None
        ctrl = self.scenario.control
        self.sphere = ctrl.features in NORMAL_SETS  # sphere, invariant: servo on the fitted normals
        # the current pose of the lines: the models at the current pose, the sphere set's first sign
        self.needs_view = (self.sphere or ctrl.interaction != "desired") and ctrl.pose_source == "view"
        self.views: dict[int, np.ndarray] = {}  # run step -> T_camera_target (4, 4), from sim/view
        self.waiting: dict[int, FeatureEstimate] = {}  # run features whose view has not arrived yet
        self.features_without_view = 0  # run features dropped because their view never came
        # pose_source lines, estimated, UR10: the joint states of each executed step (sim/state)
        self.needs_joints = needs_joint_states(self.scenario)
        self.joint_steps: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # step -> (q at start, q at end) rad
        self.features_without_state = 0  # run features dropped because the state of their previous step never came
        self.depth_key = depth_topic("arm")
        self.last_depth: DepthEstimateMessage | None = None
        if self.needs_view:
            self.inputs = [*self.inputs, (self.keys.view, View)]
        if self.needs_joints:
            self.inputs = [*self.inputs, (self.keys.state, ArmStateMessage)]
        if ctrl.interaction == "estimated":
            self.outputs = [*self.outputs, self.depth_key]

    # --- the sphere set's measurement: the fitted normals ------------------------------------------
    def measured(self, m: FeatureEstimate) -> tuple[np.ndarray, np.ndarray]:
        """s = (B3, B4) (k, 2); the sphere set: the unit normals n (k, 3) (0 where not ``n_valid``,
        normalised as the in-process measurer does) and ``n_valid``."""
        if not self.sphere:
            return super().measured(m)
        if not m.n:
            raise ValueError(f"step {m.step}: control.features {self.scenario.control.features} needs the normals n "
                             "in the features message (a features service that sends them)")
        n = np.array(m.n, float).reshape(-1, 3)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(norm > 0, norm, 1.0), np.array(m.n_valid, bool)

    def teach_mean(self) -> np.ndarray:
        """s* from the teach frames; normals: each frame oriented like the first, averaged,
        normalised (:meth:`catavs.pipeline.loop.ImageMeasurer.measure_normals`)."""
        if not self.sphere:
            return super().teach_mean()
        first = self._teach[0]
        acc = [first] + [np.where(np.sum(n * first, axis=1, keepdims=True) < 0, -n, n) for n in self._teach[1:]]
        n = acc[0] if len(acc) == 1 else np.mean(acc, axis=0)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def predicted_s_star(self) -> np.ndarray:
        model = FeatureMeasurer(self.camera_true, self.camera_est, FeatureMode.EXACT)
        lines = self.task.lines_o.transformed(self.task.T_c_o_star)
        s, ok, _ = model.measure_normals(lines) if self.sphere else model.measure(lines)
        if not ok.all():
            raise ScenarioError("lines not visible (or degenerate) at the desired pose")
        return s

    def build(self, s_star: np.ndarray) -> None:
        self.controller = ArmController(self.task, s_star, camera_from_base(self.task), model_rng(self.seed), "image")
        self.s_star = self.controller.s_star  # the sphere set's n* oriented like the model's lines

    def _start(self) -> np.ndarray:
        super()._start()
        return self.controller.s_star

    # --- the current pose of the lines (sim/view) --------------------------------------------------
    def _ready(self, step: int) -> bool:
        """The run features of ``step`` have what they wait for: their view (``needs_view``) and the
        joint states of the step before (``needs_joints``; none before the first step)."""
        return ((not self.needs_view or step in self.views)
                and (not self.needs_joints or step == 0 or step - 1 in self.joint_steps))

    def handle(self, key: str, m) -> list:
        if isinstance(m, View):
            return self._view(m)
        if self.needs_joints and key == self.keys.state:  # catavs.ArmState (sim/state)
            return self._joint_state(m)
        if (self.needs_view or self.needs_joints) and m.phase == "run" and self.stopped is None \
                and not self._ready(m.step):
            self.waiting[m.step] = m  # its view / state is on its way (another path through the router)
            self._expire(m.step)
            return []
        return super().handle(key, m)

    def _expire(self, newest: int) -> None:
        """Waiting features more than ``VIEWS_KEPT`` steps behind ``newest`` are dropped and counted
        (what they waited for never came: a driver that publishes no sim/state, a lost view), so
        the queue stays bounded and the loss is visible in ``catavs status``."""
        for old in [s for s in self.waiting if s < newest - VIEWS_KEPT]:
            del self.waiting[old]
            if self.needs_joints and old > 0 and old - 1 not in self.joint_steps:
                self.features_without_state += 1
                what, n = "sim/state", self.features_without_state
            else:
                self.features_without_view += 1
                what, n = "sim/view", self.features_without_view
            log.warning("controller-arm: dropped the features of step %d: what it waited for (%s) never came "
                        "(%d so far)", old, what, n)

    def _release(self) -> list:
        """The waiting features that are now ready, in step order."""
        out = []
        for step in sorted(s for s in self.waiting if self._ready(s)):
            out += super().handle(self.keys.estimate, self.waiting.pop(step))
        return out

    def _view(self, v: View) -> list:
        if v.phase != "run":
            return []
        self.views[v.step] = matrix_from_pose(v.T_camera_scene)
        for old in [s for s in self.views if s < v.step - VIEWS_KEPT]:  # real time: frames lag their views
            del self.views[old]
        for old in [s for s in self.waiting if s < v.step and s not in self.views]:  # its view never came: counted
            del self.waiting[old]
            self.features_without_view += 1
            log.warning("controller-arm: dropped the features of step %d: no sim/view for that step came "
                        "(%d so far)", old, self.features_without_view)
        return self._release()

    def _joint_state(self, st: ArmStateMessage) -> list:
        """The joints at the start of step ``st.step`` and at its end (``q + q_dot dt``); features
        that waited for them go on."""
        q0, qd = np.array(st.joint_positions, float), np.array(st.joint_velocities, float)
        if q0.shape != (6,) or not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qd))):
            raise ValueError(f"sim/state step {st.step}: expected 6 finite joint positions and velocities, "
                             f"got {q0.size}")
        self.joint_steps[st.step] = (q0, q0 + qd * self.scenario.control.dt_s)
        for old in [s for s in self.joint_steps if s < st.step - VIEWS_KEPT]:
            del self.joint_steps[old]
        for old in [s for s in self.waiting if 0 < s <= st.step and s - 1 not in self.joint_steps]:
            del self.waiting[old]  # the state of the step before it never came: counted
            self.features_without_state += 1
            log.warning("controller-arm: dropped the features of step %d: no sim/state for step %d came "
                        "(%d so far)", old, old - 1, self.features_without_state)
        return self._release()

    def zero_command(self, m: FeatureEstimate):
        return (self.keys.controller_command, ArmCommandMessage.from_twist(
            np.zeros(6), timestamp=m.timestamp, step=m.step, capture_ns=m.capture_ns,
            frame=self.task.twist_frame, gain=0.0, saturated=False, rank=0, condition_number=None, hold=True))

    def features_message(self, m: FeatureEstimate, s: np.ndarray, valid: np.ndarray):
        if not self.sphere:
            return super().features_message(m, s, valid)
        n_k = s.reshape(-1, 3)
        n_star = self.s_star.reshape(-1, 3)
        err = (sphere_error(n_k, n_star) if valid.all() else n_k - n_star).reshape(-1)  # lost lines: the chord
        return (self.keys.controller_features, FeaturesMessage(
            timestamp=m.timestamp, step=m.step, s=n_k.reshape(-1).tolist(), s_star=self.s_star.tolist(),
            error=err.tolist(), error_norm=float(np.linalg.norm(err)), valid=valid.tolist(), phase=m.phase,
            feature_set="sphere"))

    def control(self, m: FeatureEstimate, s: np.ndarray, valid: np.ndarray) -> list:
        T_c_o = self.views.get(m.step) if self.needs_view else None
        motion = self.joint_steps.get(m.step - 1) if self.needs_joints else None
        r = self.controller.step(m.step, s, valid, T_c_o, motion)
        # the features as the controller used them (the sphere set: oriented normals)
        used = self.controller.last_features if r.command is not None else s.reshape(-1)
        out = [self.features_message(m, used, valid)]
        if r.h_hat is not None:
            h_true = self.task.lines_o.transformed(T_c_o).h if T_c_o is not None else ()
            self.last_depth = DepthEstimateMessage(timestamp=m.timestamp, step=m.step,
                                                   h_hat_m=np.asarray(r.h_hat, float).tolist(),
                                                   h_sigma_m=np.asarray(r.h_sigma, float).tolist(),
                                                   h_true_m=np.asarray(h_true, float).tolist())
            out.append((self.depth_key, self.last_depth))
        if r.command is None:
            return self.lost(m, out, r.status)
        c = r.command
        cond = float(c.condition_number) if np.isfinite(c.condition_number) else None
        out.append((self.keys.controller_command, ArmCommandMessage.from_twist(
            c.twist_vw, timestamp=m.timestamp, step=m.step, capture_ns=m.capture_ns,
            frame=self.task.twist_frame, gain=float(c.gain), saturated=bool(c.saturated), rank=int(c.rank),
            condition_number=cond)))
        return [*out, self._status(m, "servo", float(np.linalg.norm(c.error)), float(c.gain), r.converged, r.status)]

    def figures(self) -> dict[str, float]:
        """``catavs status``: the last depth estimates (``interaction: estimated``), per line; with
        ``pose_source: lines`` the pose estimate's misfit (rms rad) and how many estimates searched."""
        d = self.last_depth
        lost = {"features_without_view": float(self.features_without_view)} if self.features_without_view else {}
        if self.features_without_state:
            lost["features_without_state"] = float(self.features_without_state)
        tracker = None if self.controller is None else self.controller.pose_tracker
        if tracker is not None and tracker.last is not None:
            lost.update(pose_rms_rad=tracker.last.rms_rad, pose_searches=float(tracker.searches))
        if d is None:
            return lost
        return {**lost, **{f"h_hat_m[{i}]": v for i, v in enumerate(d.h_hat_m)},
                **{f"h_sigma_m[{i}]": v for i, v in enumerate(d.h_sigma_m)}}


def _pioneer_depth_step(depth, n_prev, n_now, twist_prev, h_guess: float, sigma_n: float, dt: float):
    """One step of the Pioneer's online height estimate (as :func:`catavs.runner.pioneer.simulate_pioneer`):
    the line's distance d filtered from its normal's motion, the height d |(n_x, n_y)|.
    Returns (estimator, height m, its sigma m)."""
    lateral = float(np.hypot(n_now[0, 0], n_now[0, 1]))
    if depth is None:
        depth = StateDepthEstimator(np.array([h_guess / lateral]), sigma_n=sigma_n, q=1e-8)
    elif n_prev is not None and twist_prev is not None:
        depth.step(n_prev, n_now, horizontal_line_direction(n_prev), twist_prev, dt)  # u at the step's start
    return depth, float(depth.h_hat[0]) * lateral, float(depth.h_sigma[0]) * lateral


class PioneerControllerService(_Controller):
    """Line following (eqs. 24-35): :func:`catavs.control.pioneer.pioneer_control_step`."""

    name = "controller-pioneer"

    def __init__(self, params: ControllerParams, scenario: Scenario | None = None) -> None:
        super().__init__(params, scenario)
        self.config = pioneer_config(self.scenario)
        self.state = PioneerState()
        self.online_h = self.scenario.control.h_estimation == "online"
        self.depth_key = depth_topic("pioneer")
        if self.online_h:
            self.outputs = [*self.outputs, self.depth_key]
        self._depth = None
        self._n_prev = self._twist_prev = None

    def predicted_s_star(self) -> np.ndarray:
        T = desired_view(self.scenario)
        model = FeatureMeasurer(self.camera_true, self.camera_est, FeatureMode.EXACT)
        s, ok, _ = model.measure(pioneer_line(self.scenario).transformed(T))
        if not ok.all():
            raise ScenarioError("target: the line is not visible at the desired pose")
        return s

    def build(self, s_star: np.ndarray) -> None:
        self.target = pioneer_target(self.scenario, s_star.reshape(-1)[:2])

    def _estimate_height(self, m: FeatureEstimate, s: np.ndarray):
        """control.h_estimation online: update the height estimate, use it, publish it."""
        n_now = normal_from_features(s[:1])
        self._depth, h, sigma = _pioneer_depth_step(self._depth, self._n_prev, n_now, self._twist_prev,
                                                    self.scenario.control.h_hat_m, 1e-3, self.scenario.control.dt_s)
        self._n_prev = n_now
        self.config = replace(self.config, h_hat=h)
        return (self.depth_key, DepthEstimateMessage(timestamp=m.timestamp, step=m.step, h_hat_m=[h],
                                                     h_sigma_m=[sigma]))

    def zero_command(self, m: FeatureEstimate):
        return (self.keys.controller_command, PioneerCommandMessage(
            timestamp=m.timestamp, step=m.step, capture_ns=m.capture_ns,
            v=0.0, omega=0.0, y_hat=0.0, theta_hat=0.0, lateral_error=0.0,
            stage=0, status="hold", hold=True))

    def control(self, m: FeatureEstimate, s: np.ndarray, valid: np.ndarray) -> list:
        out = [self.features_message(m, s, valid)]
        if not valid.all():
            return self.lost(m, out, f"step {m.step}: the line is lost (out of view, or y <= 0)")
        if self.online_h:
            out.append(self._estimate_height(m, s))
        cmd, self.state = pioneer_control_step(s[0], self.config, self.target, self.state)
        self._twist_prev = np.array([cmd.v, 0.0, 0.0, 0.0, 0.0, cmd.omega])
        out.append((self.keys.controller_command, PioneerCommandMessage(
            timestamp=m.timestamp, step=m.step, capture_ns=m.capture_ns,
            v=float(cmd.v), omega=float(cmd.omega), y_hat=float(cmd.y_hat),
            theta_hat=float(cmd.theta_hat), lateral_error=float(cmd.lateral_error), stage=int(cmd.stage),
            status=cmd.status)))
        err = float(np.linalg.norm(s.reshape(-1) - self.s_star))
        return [*out, self._status(m, "servo", err, 0.0, False, cmd.status)]
