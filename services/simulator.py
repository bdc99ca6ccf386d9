"""simulator: the arm (UR10 or free flyer) or the Pioneer, standing in for the hardware, in lock step.

``mode: lockstep`` (default, this module): one control step per controller answer, so the run is
the same as in one process whatever the services' speed. The simulator waits for the services in
``wait_for`` (liveliness), publishes the scenario, then ``teach_frames`` views of the desired
pose ("teach", s* taught), then a view per step of the run ("run"); after each controller status
it applies the step's command (limits applied and reported in the executed command) and publishes
the next view (first: what the loop waits for; ``handle`` yields it before the rest is made, so it
leaves while the simulator makes them), with the true pose, then the executed command and the robot
state. The run ends when the controller reports
convergence or stops, the step budget runs out, or the plant ends it (the Pioneer covered its
distance or crossed under the line, :meth:`~catavs.pipeline.pioneer.PioneerPlant.end_of_run`):
RunEnd.

``mode: realtime`` (deployments) is the real-time driver, :mod:`catavs.services.realtime_driver`
(same service name and parameters: ``SimulatorService(params)`` builds it when the mode says so):
every ``dt_s`` of wall-clock time the latest command is applied, under a safety watchdog, the
robot's state kept on disk for a restart mid-run.

``driver`` picks the robot (:mod:`catavs.pipeline.driver`): ``simulator`` (default: the simulated
arm or Pioneer) or ``ros2`` (real time only: a ROS 2 robot over rmw_zenoh, parameters ``ros2``,
:mod:`catavs.ros2.driver`). The plant (:class:`~catavs.pipeline.arm.ArmPlant`,
:class:`~catavs.pipeline.pioneer.PioneerPlant`) comes from the robot registry
(:mod:`catavs.runner.robots`) and owns the robot's state and its snapshot; the same entry names
the robot's drivers and its step (a command applied, the executed command and the state
message), so nothing here asks which robot it has.

Frame-to-command latency (both modes): a command carrying its frame's ``capture_ns`` is timed on
arrival (wall clock, ms); the executed command reports it (``frame_to_command_ms``) and the status
figures give ``frame_to_command_ms_p50`` / ``_p99`` over the last 2000 commands.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterable, Iterator
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from catavs import __version__
from catavs.pipeline.loop import TEACH_FRAMES
from catavs.runner.robots import robot_for
from catavs.runtime.service import Service
from catavs.scenario import scenario_to_json
from catavs.schemas import (
    ControllerStatus,
    FeaturesMessage,
    PoseInFrame,
    RunEnd,
    ScenarioMessage,
    View,
)
from catavs.schemas.sim import pose_from_matrix

from .common import ServiceParams, sim_time
from .ros2_driver import Ros2Params

__all__ = ["SimulatorParams", "SimulatorService"]

log = logging.getLogger(__name__)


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
    """The lock-step simulator (module doc); ``SimulatorService(params)`` with ``mode: realtime``
    builds the real-time driver (:class:`catavs.services.realtime_driver.RealtimeDriverService`)."""

    name = "simulator"

    def __new__(cls, params: SimulatorParams | None = None, *args, **kwargs):
        if cls is SimulatorService and params is not None and params.mode == "realtime":
            from .realtime_driver import RealtimeDriverService

            cls = RealtimeDriverService
        return super().__new__(cls)

    def __init__(self, params: SimulatorParams) -> None:
        self.params = params
        self.scenario, self.seed, self.keys = params.load()
        sc = self.scenario
        self.robot_spec = robot_for(sc)  # the robot registry's entry (catavs.runner.robots)
        self.dt = sc.control.dt_s
        self.wait_for = list(params.wait_for)
        self.inputs = [(self.keys.controller_all, (self.robot_spec.command_type, ControllerStatus, FeaturesMessage))]
        self.ignored = [self.keys.controller_features, self.keys.depth]  # on controller/*, not needed: not decoded
        self.outputs = [self.keys.scenario, self.keys.view, self.keys.pose, self.keys.state, self.keys.command,
                        self.keys.end]
        self.plant = self.robot_spec.plant(sc)
        self.driver = self._make_driver()
        self.max_steps = params.max_steps or self.robot_spec.step_budget(sc)
        self.command = None
        self.finished = False
        self.step = 0
        self.last_error = 0.0
        self.stale_commands = 0  # the real-time driver's (commands older than its timeout)
        self._f2c_ms: deque[float] = deque(maxlen=2000)  # frame-to-command latencies (module doc)
        self._pending: tuple[list, float] | None = None  # lockstep: the last view sent, and when
        self.resent = self.duplicates = 0  # lockstep: views re-sent, late duplicate answers ignored
        self.future_messages = 0  # commands or statuses for a step whose view was not sent yet (refused)
        self.tick_period_s = min(1.0, params.resend_after_s / 2)

    @property
    def robot(self):
        """The simulated robot (the plant's: the arm or free flyer, or the unicycle)."""
        return self.plant.robot

    @property
    def states(self) -> list[np.ndarray]:
        """Pioneer: the track of states since the start (the plant's)."""
        return self.plant.states

    @property
    def distance(self) -> float:
        """Pioneer: the distance travelled (m, the plant's)."""
        return self.plant.distance

    def _make_driver(self):
        """The robot's driver (its registry entry's): simulated, or the ROS 2 robot."""
        if self.params.driver == "ros2":
            return self.robot_spec.ros2_driver(self.plant, self.params.ros2)
        return self.robot_spec.simulated_driver(self.plant)

    def figures(self) -> dict[str, float]:
        if not self._f2c_ms:
            return {}
        ms = np.array(self._f2c_ms)
        return {"frame_to_command_ms_p50": float(np.percentile(ms, 50)),
                "frame_to_command_ms_p99": float(np.percentile(ms, 99)), "commands_timed": float(ms.size)}

    # --- what the camera sees and the truth -------------------------------------------------------
    def _T_camera_scene(self, phase: str) -> np.ndarray:
        return self.plant.T_camera_scene_star if phase == "teach" else self.plant.T_camera_scene()

    def _view(self, step: int, phase: str, pose: bool = True) -> list:
        """The View of ``step`` (and, in the run, the true pose unless ``pose`` is False)."""
        stamp = sim_time(step if phase == "run" else 0, self.dt)
        out = [(self.keys.view, View(timestamp=stamp, step=step, phase=phase,
                                     T_camera_scene=pose_from_matrix(self._T_camera_scene(phase))))]
        if phase == "run" and pose:
            out.append((self.keys.pose, self._pose(stamp)))
        if self.params.mode == "lockstep":
            self._pending = (out[:1], time.monotonic())
        return out

    def _pose(self, stamp, T_world_moving: np.ndarray | None = None) -> PoseInFrame:
        """The true pose message: the moving frame in the world now, or ``T_world_moving`` (4, 4)."""
        T = self.plant.T_world_moving() if T_world_moving is None else T_world_moving
        return PoseInFrame(timestamp=stamp, frame_id="world", pose=pose_from_matrix(T))

    def _scenario_message(self) -> list:
        sc = self.scenario
        return [(self.keys.scenario, ScenarioMessage(scenario_json=scenario_to_json(sc), name=sc.name,
                                                     catavs_version=__version__, seed=self.seed,
                                                     feature_mode="image"))]

    def on_start(self) -> list:
        self.driver.open()
        return self._scenario_message() + (self._view(0, "teach") if self.params.teach_frames
                                           else self._view(0, "run"))

    # --- lock-step ------------------------------------------------------------------------------------
    def handle(self, key: str, message) -> Iterable:
        if self.finished or isinstance(message, FeaturesMessage):
            return []
        if message.step > self.step and getattr(message, "phase", "run") == "run":  # its view was not sent: forged
            self.future_messages += 1
            log.warning("simulator: ignored a %s for step %d at step %d (from the future; %d so far)",
                        type(message).__name__, message.step, self.step, self.future_messages)
            return []
        if isinstance(message, self.robot_spec.command_type):
            if message.capture_ns is not None:  # frame-to-command latency, reported per command
                ms = max(0.0, (time.time_ns() - message.capture_ns) / 1e6)
                message = message.model_copy(update={"frame_to_command_ms": ms})
                self._f2c_ms.append(ms)
            return self._command(message)
        return self._status(message)

    def _command(self, message) -> list:
        """A command for the step under way: kept until the controller's status for that step."""
        self.command = message
        return []

    def _status(self, st: ControllerStatus) -> Iterable:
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
        report = self._execute(self.command)
        self.command = None
        self.step += 1
        done = self._done(st.step, st.converged and self.plant.converges_by_controller, st.status)
        if done:
            return self._report(report) + self._end(*done)
        return self._view_first(self._view(self.step, "run", pose=False), self.plant.T_world_moving(), report)

    def _view_first(self, view: list, T_world_moving: np.ndarray, report) -> Iterator:
        """The next ``view`` first: it is what the loop waits for (the camera renders it); then,
        made only once it has left (the runtime puts each output as this iteration yields it, so
        the camera renders meanwhile), the true pose (``T_world_moving``, taken with the view) and
        the step's ``report`` (the executed command and the state, from values taken at the step:
        they only go to the recorder and the viewers)."""
        yield from view
        yield self.keys.pose, self._pose(view[0][1].timestamp, T_world_moving)
        yield from self._report(report)

    def _done(self, step: int, converged: bool = False, status: str = "") -> tuple[bool, str] | None:
        """The end-of-run rule after step ``step`` was applied: the controller's convergence
        (``converged``, its ``status``), the plant's own end (the Pioneer's distance, or under the
        line), or the step budget; (converged, status), None while the run goes on."""
        if converged:
            return True, status
        ended = self.plant.end_of_run(step)
        if ended is None and self.step >= self.max_steps:
            ended = "step limit reached"
        return None if ended is None else (self.plant.converged_at_end(ended), ended)

    def _execute(self, cmd):
        """``cmd`` executed now (the robot's step, its registry entry's); returns its report, a
        callable (:meth:`_report` makes the messages)."""
        return self.robot_spec.execute(self.plant, self.driver, cmd, self.dt, sim_time(cmd.step, self.dt))

    def _report(self, report) -> list:
        """The messages of an executed step's ``report`` (:meth:`_execute`): the executed command, the state."""
        executed, state = report()
        return [(self.keys.command, executed)] + ([(self.keys.state, state)] if state is not None else [])

    def _apply(self, cmd) -> list:
        """``cmd`` executed (the robot's step, its registry entry's): the executed command, the state."""
        return self._report(self._execute(cmd))

    def _end(self, converged: bool, status: str, **timing) -> list:
        self.finished = True
        stamp = sim_time(self.step, self.dt)
        lim = self.plant.limit_counts()
        return [(self.keys.pose, self._pose(stamp)),
                (self.keys.end, RunEnd(timestamp=stamp, steps=self.step, converged=converged, status=status,
                                       final_feature_error=self.last_error,
                                       velocity_limited_steps=lim["velocity"],
                                       position_limited_steps=lim["position"],
                                       near_singular_steps=lim["near_singular"],
                                       wheel_limited_steps=lim["wheel"], **timing))]

    def on_stop(self) -> list:
        """The driver stopped and closed."""
        self.driver.stop()
        self.driver.close()
        return []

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
        return self._resend()
