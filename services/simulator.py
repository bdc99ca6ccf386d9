"""simulator: the arm (UR10 or free flyer) or the Pioneer, standing in for the hardware.

``mode: lockstep`` (default): one control step per controller answer, so the run is the same as
in one process whatever the services' speed. The simulator waits for the services in
``wait_for`` (liveliness), publishes the scenario, then ``teach_frames`` views of the desired
pose ("teach", s* taught), then a view per step of the run ("run"); after each controller status
it applies the step's command (limits applied and reported in the executed command) and publishes
the next view, with the true pose and the robot state. The run ends when the controller reports
convergence or stops, the step budget runs out, or (Pioneer) the distance is covered: RunEnd.

``mode: realtime`` (deployments): every ``dt_s`` of wall-clock time the latest command is
applied and a view is published; frames the pipeline cannot keep up with are its problem. The
safety watchdog of the driver: when no command arrived for ``command_timeout_s``, or a service
in ``watch`` (the controller) lost its liveliness token (it died, or the link to its host is
down), zero velocity is applied (and published as the executed command) and a Watchdog
"stopped" says why; the first fresh command after that publishes Watchdog "running" and the robot
moves again. A command for a frame older than the timeout (a backlog flushed after a link came
back) is ignored and counted. ``state_file`` keeps the robot's state on disk at every tick: a
driver restarted in the middle of a run puts the robot back where it was (hardware would not
have moved) and carries on with the run.

``driver`` picks the robot (:mod:`catavs.pipeline.driver`): ``simulator`` (default: the simulated
arm or Pioneer) or ``ros2`` (real time only: a ROS 2 robot over rmw_zenoh, parameters ``ros2``,
:mod:`catavs.services.ros2_driver`; the watchdog above applies unchanged and also stops the robot
when its state stops coming).

Frame-to-command latency (both modes): a command carrying its frame's ``capture_ns`` is timed on
arrival (wall clock, ms); the executed command reports it (``frame_to_command_ms``) and the status
figures give ``frame_to_command_ms_p50`` / ``_p99`` over the last 2000 commands.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections import deque
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from catavs import __version__
from catavs.control.pioneer import predicted_steady_state_lateral_error
from catavs.geometry import pose_inverse
from catavs.pipeline.arm import ArmPlant, arm_task
from catavs.pipeline.driver import SimulatedArmDriver, SimulatedPioneerDriver
from catavs.pipeline.pioneer import (
    camera_pose_world,
    desired_view,
    pioneer_converged,
    pioneer_plant,
    pioneer_step_budget,
)
from catavs.runtime.service import Service
from catavs.scenario import ArmScenario, scenario_to_json
from catavs.schemas import (
    ArmCommandMessage,
    ArmStateMessage,
    ControllerStatus,
    FeaturesMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
    RunEnd,
    ScenarioMessage,
    View,
    Watchdog,
)
from catavs.schemas.sim import pose_from_matrix

from .common import ServiceParams, sim_time
from .ros2_driver import Ros2ArmDriver, Ros2Params, Ros2PioneerDriver

__all__ = ["SimulatorParams", "SimulatorService"]

log = logging.getLogger(__name__)

TEACH_FRAMES = 5


class SimulatorParams(ServiceParams):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    teach_frames: int = Field(TEACH_FRAMES, ge=0, description="Views of the desired pose that teach s*.")
    wait_for: list[str] = Field(default_factory=list, description="Services to wait for before starting.")
    max_steps: int | None = Field(None, gt=0, description="Step budget (default: the scenario's).")
    command_timeout_s: float = Field(0.2, gt=0, description="realtime: stop when commands stop for this long.")
    watch: list[str] = Field(default_factory=list, description="realtime: stop when these services' liveliness "
                             "goes (the controller: it died, or the link is down).")
    state_file: str | None = Field(None, description="realtime: keep the robot's state here (restart mid-run).")
    resend_after_s: float = Field(10.0, gt=0, description="lockstep: re-send the view nobody answered after this "
                                  "long (a message lost while the router restarted).")
    driver: Literal["simulator", "ros2"] = Field("simulator", description="The robot: the simulated one, or a "
                                                 "ROS 2 robot over rmw_zenoh (realtime only).")
    ros2: Ros2Params = Field(default_factory=Ros2Params, description="driver ros2: where the robot is, its topics.")

    @model_validator(mode="after")
    def _ros2_realtime(self) -> SimulatorParams:
        if self.driver == "ros2" and self.mode != "realtime":
            raise ValueError("driver ros2 runs in real time: set mode realtime")
        return self


class SimulatorService(Service):
    name = "simulator"

    def __init__(self, params: SimulatorParams) -> None:
        self.params = params
        self.scenario, self.seed, self.keys = params.load()
        sc = self.scenario
        self.arm = isinstance(sc, ArmScenario)
        self.dt = sc.control.dt_s
        self.wait_for = list(params.wait_for)
        self.inputs = [(self.keys.controller_all, (ArmCommandMessage, PioneerCommandMessage, ControllerStatus,
                                                   FeaturesMessage))]
        self.outputs = [self.keys.scenario, self.keys.view, self.keys.pose, self.keys.state, self.keys.command,
                        self.keys.end] + ([self.keys.watchdog] if params.mode == "realtime" else [])
        if self.arm:
            self.task = arm_task(sc)
            self.plant = ArmPlant(self.task)
            budget = sc.control.max_steps
        else:
            self.robot = pioneer_plant(sc)
            self.x0 = self.robot.state[0].copy()
            self.states = [self.x0]
            self.distance = 0.0
            budget = pioneer_step_budget(sc, sc.control.v_mps, self.dt)
        self.driver = self._make_driver()
        self._camera_info_sent = False  # driver ros2 with an image topic: CameraInfo goes with the first frame
        if params.driver == "ros2" and params.ros2.image_topic:  # the robot's camera is the camera source
            self.outputs += [self.keys.camera_info, self.keys.frame, self.keys.image]
        self._states_saved = 1  # Pioneer: states already in the state file's track (x0 is in the state)
        self.max_steps = params.max_steps or budget
        self.command = None
        self.finished = False
        self.step = 0
        self.last_error = 0.0
        self.wheel_limited = 0
        self._held = None  # realtime: the command being held until the next one (or the timeout)
        self._f2c_ms: deque[float] = deque(maxlen=2000)  # frame-to-command latencies (module doc)
        self._restored = False  # realtime: restarted mid-run from the state file
        self._pending: tuple[list, float] | None = None  # lockstep: the last view sent, and when
        self.resent = self.duplicates = 0  # lockstep: views re-sent, late duplicate answers ignored
        self.future_messages = 0  # commands or statuses for a step whose view was not sent yet (refused)
        self.stops = self.resumes = 0  # realtime: watchdog changes to stopped / running (in the state file)
        if params.mode == "lockstep":
            self.tick_period_s = min(1.0, params.resend_after_s / 2)
        if params.mode == "realtime":
            self.tick_period_s = self.dt
            self._tick_phase, self._tick_i, self._last_cmd_time = "teach", 0, None
            self.watch = list(params.watch)
            self._lost: set[str] = set()
            self._watchdog = "running"
            self._lag = max(1, math.ceil(params.command_timeout_s / self.dt))
            self.stale_commands = 0
            self._view_sent: dict[int, float] = {}  # step -> when its view left (frame-to-command latency)
            self._latency_s: list[float] = []
            if params.state_file and Path(params.state_file).is_file():
                self._restore(json.loads(Path(params.state_file).read_text(encoding="utf-8")))

    def _make_driver(self):
        if self.params.driver == "ros2":
            return Ros2ArmDriver(self.plant, self.params.ros2) if self.arm else \
                Ros2PioneerDriver(self.robot, self.params.ros2, start=pioneer_plant(self.scenario).state[0])
        return SimulatedArmDriver(self.plant) if self.arm else SimulatedPioneerDriver(self.robot)

    def figures(self) -> dict[str, float]:
        if not self._f2c_ms:
            return {}
        ms = np.array(self._f2c_ms)
        return {"frame_to_command_ms_p50": float(np.percentile(ms, 50)),
                "frame_to_command_ms_p99": float(np.percentile(ms, 99)), "commands_timed": float(ms.size)}

    # --- what the camera sees and the truth -------------------------------------------------------
    def _T_camera_scene(self, phase: str) -> np.ndarray:
        if self.arm:
            return self.task.T_c_o_star if phase == "teach" else self.plant.T_camera_target()
        return desired_view(self.scenario) if phase == "teach" else pose_inverse(camera_pose_world(self.robot.state[0]))

    def _view(self, step: int, phase: str) -> list:
        stamp = sim_time(step if phase == "run" else 0, self.dt)
        out = [(self.keys.view, View(timestamp=stamp, step=step, phase=phase,
                                     T_camera_scene=pose_from_matrix(self._T_camera_scene(phase))))]
        if phase == "run":
            out.append((self.keys.pose, self._pose(stamp)))
        if self.params.mode == "lockstep":
            self._pending = (out[:1], time.monotonic())
        return out

    def _pose(self, stamp) -> PoseInFrame:
        if self.arm:
            T = self.plant.T_world_camera() if self.task.eye_in_hand else self.plant.T_world_target()
        else:
            T = camera_pose_world(self.robot.state[0])
        return PoseInFrame(timestamp=stamp, frame_id="world", pose=pose_from_matrix(T))

    def on_start(self) -> list:
        sc = self.scenario
        self.driver.open()
        out = [(self.keys.scenario, ScenarioMessage(scenario_json=scenario_to_json(sc), name=sc.name,
                                                    catavs_version=__version__, seed=self.seed, feature_mode="image"))]
        if self.params.mode == "realtime":
            if self._restored:  # a driver restarted mid-run: stopped until commands come
                out += self._watch("stopped", f"driver restarted at step {self.step}: waiting for commands", None)
            return out
        return out + (self._view(0, "teach") if self.params.teach_frames else self._view(0, "run"))

    # --- lock-step ------------------------------------------------------------------------------------
    def handle(self, key: str, message) -> list:
        if self.finished or isinstance(message, FeaturesMessage):
            return []
        if message.step > self.step and getattr(message, "phase", "run") == "run":  # its view was not sent: forged
            self.future_messages += 1
            log.warning("simulator: ignored a %s for step %d at step %d (from the future; %d so far)",
                        type(message).__name__, message.step, self.step, self.future_messages)
            return []
        if isinstance(message, (ArmCommandMessage, PioneerCommandMessage)):
            if message.capture_ns is not None:  # frame-to-command latency, reported per command
                ms = max(0.0, (time.time_ns() - message.capture_ns) / 1e6)
                message = message.model_copy(update={"frame_to_command_ms": ms})
                self._f2c_ms.append(ms)
            if self.params.mode == "realtime" and message.hold:  # a stop request: always honoured, at once
                self.command = None
                if self._held is None:
                    return []
                self._held = self._zero(self._held)
                return self._watch("stopped", "the controller holds (lines lost, or features stale)", None)
            if self.params.mode == "realtime":
                if message.step < self.step - self._lag:
                    self.stale_commands += 1
                    log.warning("simulator: ignored a command for step %d at step %d (older than the %g s "
                                "timeout; %d so far)", message.step, self.step, self.params.command_timeout_s,
                                self.stale_commands)
                    return []
                self._last_cmd_time = time.monotonic()
                sent = self._view_sent.pop(message.step, None)
                if sent is not None:
                    self._latency_s.append(self._last_cmd_time - sent)
            self.command = message
            return []
        if self.params.mode == "realtime":
            return self._realtime_status(message)
        st: ControllerStatus = message
        view = self._pending[0][0][1] if self._pending else None
        if view is not None and (st.phase != view.phase or st.step != view.step):
            self.duplicates += 1  # a late answer to a view already answered (it was re-sent)
            log.warning("simulator: ignored a %s status for step %d (waiting for %s step %d; %d so far)",
                        st.phase, st.step, view.phase, view.step, self.duplicates)
            return []
        if st.phase == "teach":
            if st.step + 1 < self.params.teach_frames:
                return self._view(st.step + 1, "teach")
            return self._view(0, "run")
        if st.step != self.step:
            raise ValueError(f"controller status for step {st.step}, the simulator is at step {self.step}")
        if st.mode != "servo" or self.command is None or self.command.step != st.step:
            return self._end(False, st.status if st.mode in ("stopped", "hold") else f"step {st.step}: no command")
        self.last_error = st.error_norm
        out = self._apply(self.command)
        self.command = None
        self.step += 1
        done = self._done(st)
        return out + (self._end(*done) if done else self._view(self.step, "run"))

    def _done(self, st: ControllerStatus) -> tuple[bool, str] | None:
        if self.arm:
            if st.converged:
                return True, st.status
        else:
            if self.robot.state[0][1] <= 0:
                return False, f"step {st.step}: the robot crossed under the line (y <= 0)"
            if self.robot.state[0][0] - self.x0[0] >= self.scenario.distance_m:
                return self._pioneer_outcome(f"covered {self.scenario.distance_m:g} m along the line")
        if self.step >= self.max_steps:
            return (False, "step limit reached") if self.arm else self._pioneer_outcome("step limit reached")
        return None

    def _pioneer_done(self) -> tuple[bool, str] | None:
        """Real time: the Pioneer's run ends under the line, or when it covered its distance."""
        x, y, _ = self.robot.state[0]
        if y <= 0:
            return False, f"step {self.step}: the robot crossed under the line (y <= 0)"
        if x - self.x0[0] >= self.scenario.distance_m:
            return self._pioneer_outcome(f"covered {self.scenario.distance_m:g} m along the line")
        return None

    def _pioneer_outcome(self, status: str) -> tuple[bool, str]:
        sc = self.scenario
        pred = float(predicted_steady_state_lateral_error(sc.target.y_star_m, sc.line_height_m, sc.control.h_hat_m,
                                                          sc.target.kind))
        return pioneer_converged(sc, np.array(self.states), status, pred), status

    def _apply(self, cmd) -> list:
        stamp = sim_time(cmd.step, self.dt)
        if self.arm:
            q0 = self.plant.joint_state()
            te, re = self.plant.pose_error()
            twist = np.array([cmd.v_x, cmd.v_y, cmd.v_z, cmd.w_x, cmd.w_y, cmd.w_z])
            a = self.driver.apply_velocity(twist, self.dt).applied
            executed = cmd.model_copy(update=dict(zip(
                ["applied_v_x", "applied_v_y", "applied_v_z", "applied_w_x", "applied_w_y", "applied_w_z"],
                [float(x) for x in a], strict=True)))
            out = [(self.keys.command, executed)]
            if q0 is not None:
                qd = (self.plant.joint_state() - q0) / self.dt
                out.append((self.keys.state, ArmStateMessage(
                    timestamp=stamp, step=cmd.step, joint_positions=q0.tolist(), joint_velocities=qd.tolist(),
                    translation_error_m=te, rotation_error_deg=re)))
            return out
        x, y, th = self.robot.state[0]
        rep = self.driver.apply_velocity(np.array([cmd.v, cmd.omega]), self.dt)
        av, aw = float(rep.applied[0]), float(rep.applied[1])
        self.wheel_limited += int(rep.wheel_limited)
        out = [(self.keys.command, cmd.model_copy(update={"applied_v": av, "applied_omega": aw})),
               (self.keys.state, PioneerStateMessage(timestamp=stamp, step=cmd.step, x=float(x), y=float(y),
                                                     theta=float(th), distance_travelled=self.distance))]
        self.distance += abs(av) * self.dt
        self.states.append(self.robot.state[0].copy())
        return out

    def _end(self, converged: bool, status: str) -> list:
        self.finished = True
        stamp = sim_time(self.step, self.dt)
        lim = self.plant.limits if self.arm else {}
        timing = {"stale_commands": self.stale_commands} if self.params.mode == "realtime" else {}
        if self.params.mode == "realtime" and self._latency_s:  # since the driver's last start
            ms = np.array(self._latency_s) * 1e3
            timing.update(frame_to_command_p50_ms=float(np.percentile(ms, 50)),
                          frame_to_command_p99_ms=float(np.percentile(ms, 99)), commanded_frames=len(ms))
        return [(self.keys.pose, self._pose(stamp)),
                (self.keys.end, RunEnd(timestamp=stamp, steps=self.step, converged=converged, status=status,
                                       final_feature_error=self.last_error,
                                       velocity_limited_steps=lim.get("velocity", 0),
                                       position_limited_steps=lim.get("position", 0),
                                       near_singular_steps=lim.get("near_singular", 0),
                                       wheel_limited_steps=self.wheel_limited, **timing))]

    # --- real time ------------------------------------------------------------------------------------
    def _realtime_status(self, st: ControllerStatus) -> list:
        self.last_error = st.error_norm
        if st.phase == "run" and (st.converged or st.mode == "stopped"):
            out = self._end(st.converged, st.status)
            self._persist()
            return out
        return []

    def _zero(self, cmd):
        zero = dict.fromkeys(("v_x", "v_y", "v_z", "w_x", "w_y", "w_z") if self.arm else ("v", "omega"), 0.0)
        return cmd.model_copy(update={**zero, "step": self.step})

    def _watch(self, state: str, reason: str, age: float | None) -> list:
        """A Watchdog message when the state changes (none otherwise)."""
        if state == self._watchdog:
            return []
        self._watchdog = state
        self.stops, self.resumes = self.stops + (state == "stopped"), self.resumes + (state != "stopped")
        (log.warning if state == "stopped" else log.info)("simulator: watchdog %s: %s", state, reason)
        return [(self.keys.watchdog, Watchdog(timestamp=sim_time(self.step, self.dt), step=self.step, state=state,
                                              reason=reason, command_age_s=age, wall_time_ns=time.time_ns()))]

    def on_liveliness(self, name: str, alive: bool) -> list:
        if alive:  # back: the robot moves again only on a command sent after this
            self._lost.discard(name)
            self._last_cmd_time = None
            return []
        self._lost.add(name)
        if self.finished or self._held is None:
            return []
        age = None if self._last_cmd_time is None else time.monotonic() - self._last_cmd_time
        return self._watch("stopped", f"{name} lost (it stopped, or the link is down)", age)

    def on_stop(self) -> list:
        """realtime: the driver's last act, before anything else stops: zero velocity applied and
        Watchdog "stopped" (reason "shutdown"); then, in every mode, the driver stopped and closed."""
        out = []
        if self.params.mode == "realtime" and not self.finished:
            age = None if self._last_cmd_time is None else time.monotonic() - self._last_cmd_time
            out = self._watch("stopped", "shutdown", age)
            if self._held is not None:
                self._held = self._zero(self._held)
                out += self._apply(self._held)
            self.command = None
            self._persist()
        self.driver.stop()
        self.driver.close()
        return out

    def _resend(self) -> list:
        """lockstep: the last view again when nobody answered it for ``resend_after_s``."""
        if self.finished or self._pending is None:
            return []
        out, sent = self._pending
        if time.monotonic() - sent < self.params.resend_after_s:
            return []
        self.resent += 1
        self._pending = (out, time.monotonic())
        log.warning("simulator: no answer to %s view %d for %g s: sent again (%d so far)", out[0][1].phase,
                    out[0][1].step, self.params.resend_after_s, self.resent)
        return list(out)

    def tick(self) -> list:
        if self.params.mode == "lockstep":
            return self._resend()
        if self.finished:
            return []
        self.driver.read_state()
        if self._tick_phase == "teach":
            if self._tick_i < self.params.teach_frames:
                self._tick_i += 1
                return self._view(self._tick_i - 1, "teach")
            self._tick_phase = "run"
            return self._view(0, "run")
        camera = self._robot_camera() if self.params.driver == "ros2" else []
        now = time.monotonic()
        age = None if self._last_cmd_time is None else now - self._last_cmd_time
        robot_alive = self.driver.keep_alive()
        fresh = age is not None and age <= self.params.command_timeout_s and not self._lost and robot_alive
        out = camera
        if fresh and (self.command is not None or self._watchdog == "running"):
            held = self.command if self.command is not None else self._held
            self._held = held.model_copy(update={"step": self.step})
            out += self._watch("running", "commands are back", age)
            out += self._apply(self._held)
        elif self._held is not None:  # the robot was moving (or holds): the watchdog stops it
            if not robot_alive:
                why = f"the robot's state stopped coming (older than {self.params.ros2.state_timeout_ms:g} ms)"
            elif self._lost:
                why = f"{', '.join(sorted(self._lost))} lost (it stopped, or the link is down)"
            elif age is None:
                why = "no command since the controller came back"
            else:
                why = f"no command for {age * 1000:.0f} ms (timeout {self.params.command_timeout_s * 1000:.0f} ms)"
            out += self._watch("stopped", why, age)
            out += self._apply(self._zero(self._held))
        self.command = None
        self.step += 1
        ended = None if self.arm else self._pioneer_done()
        if ended is not None:
            out += self._end(*ended)
        elif self.step >= self.max_steps:
            out += self._end(False, "step limit reached")
        else:
            out += self._view(self.step, "run")
            self._view_sent[self.step] = time.monotonic()
            for old in [k for k in self._view_sent if k < self.step - self._lag]:
                del self._view_sent[old]
        self._persist()
        return out

    def _robot_camera(self) -> list:
        """driver ros2 with an image topic: the robot's camera frames as the pipeline's frames."""
        from catavs.scenario import cameras
        from catavs.schemas import FrameInfo, Timestamp

        from .camera import camera_info

        out = []
        for stamp_ns, image in self.driver.images():
            if not self._camera_info_sent:
                out.append((self.keys.camera_info, camera_info(cameras(self.scenario)[1])))
                self._camera_info_sent = True
            out += [(self.keys.frame, FrameInfo(timestamp=Timestamp.from_ns(stamp_ns), step=self.step, phase="run")),
                    (self.keys.image, image)]
        return out

    # --- the driver's state on disk (realtime restarts) ---------------------------------------------
    def _persist(self) -> None:
        path = self.params.state_file
        if path is None:
            return
        state = {"step": self.step, "last_error": self.last_error, "finished": self.finished,
                 "watchdog": self._watchdog, "stale_commands": self.stale_commands, "stops": self.stops,
                 "resumes": self.resumes}
        if self.arm:
            state["arm"] = self.plant.snapshot()
        else:
            state["pioneer"] = {"state": self.robot.state[0].tolist(), "x0": self.x0.tolist(),
                                "distance": self.distance, "wheel_limited": self.wheel_limited}
        try:
            tmp = f"{path}.tmp"
            Path(tmp).write_text(json.dumps(state), encoding="utf-8")
            os.replace(tmp, path)
            if not self.arm and len(self.states) > self._states_saved:  # the track, one line per applied step
                with open(f"{path}.states", "a", encoding="utf-8") as f:
                    f.writelines(json.dumps(x.tolist()) + "\n" for x in self.states[self._states_saved:])
                self._states_saved = len(self.states)
        except OSError as err:  # never at the cost of this tick's outputs (the watchdog's report)
            log.error("simulator: cannot save the robot's state to %s: %s", path, err)

    def _restore(self, state: dict) -> None:
        from catavs.errors import CatavsError
        from catavs.sim.pioneer import SimulatedPioneer

        path = self.params.state_file
        try:
            self.step, self.last_error = int(state["step"]), float(state["last_error"])
            self.finished, self.stale_commands = bool(state["finished"]), int(state.get("stale_commands", 0))
            self.stops, self.resumes = int(state.get("stops", 0)), int(state.get("resumes", 0))
            if self.arm:
                self.plant.restore(state["arm"])
            else:
                p = state["pioneer"]
                self.robot = SimulatedPioneer(np.array(p["state"], float), self.robot.limits)
                self.driver = self._make_driver()
                self.x0, self.distance = np.array(p["x0"], float), float(p["distance"])
                self.wheel_limited = int(p["wheel_limited"])
                self.states = [self.x0] + _track(Path(f"{path}.states"))
                self._states_saved = len(self.states)
        except (KeyError, TypeError, ValueError) as err:
            raise CatavsError(f"simulator: the state file {path} is damaged ({type(err).__name__}: {err}); "
                              "remove it to start the run again from the initial pose") from None
        self._tick_phase = "run"
        self._restored = True
        self.wait_for = []  # the run is under way: do not wait for the base (the link may be down)
        log.warning("simulator: restarted at step %d from %s", self.step, path)


def _track(path: Path) -> list[np.ndarray]:
    """The Pioneer states saved in ``path`` (one JSON line each); a last line cut by a crash is
    dropped."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(np.array(json.loads(line), float).reshape(3))
        except ValueError:
            break
    return out
