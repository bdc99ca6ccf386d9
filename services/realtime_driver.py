"""simulator with ``mode: realtime``: the real-time driver (deployments), the lock-step
simulator's (:mod:`catavs.services.simulator`) plant, views and messages, driven by the clock.

Every ``dt_s`` of wall-clock time the latest command is applied and a view is published; frames
the pipeline cannot keep up with are its problem. The safety watchdog of the driver: when no
command arrived for ``command_timeout_s``, or a service in ``watch`` (the controller) lost its
liveliness token (it died, or the link to its host is down), zero velocity is applied (and
published as the executed command) and a Watchdog "stopped" says why; the first fresh command
after that publishes Watchdog "running" and the robot moves again. A command for a frame older
than the timeout (a backlog flushed after a link came back) is ignored and counted.
``state_file`` keeps the robot's state on disk at every tick (the plant's snapshot; the Pioneer's
track in ``<state_file>.states``, one line per applied step): a driver restarted in the middle of
a run puts the robot back where it was (hardware would not have moved) and carries on with the run.

``driver: ros2``: a ROS 2 robot over rmw_zenoh (:mod:`catavs.ros2.driver`); the watchdog
above applies unchanged and also stops the robot when its state stops coming; with an image topic,
the robot's camera is the pipeline's camera.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from pathlib import Path

import numpy as np

from catavs.errors import CatavsError
from catavs.runtime.latency import LatencyHistogram
from catavs.schemas import ArmCommandMessage, ControllerStatus, PioneerCommandMessage, Watchdog

from .common import sim_time
from .simulator import SimulatorParams, SimulatorService

__all__ = ["RealtimeDriverService"]

log = logging.getLogger(__name__)


class RealtimeDriverService(SimulatorService):
    """``simulator`` in real time (module doc)."""

    def __init__(self, params: SimulatorParams) -> None:
        super().__init__(params)
        self.outputs.append(self.keys.watchdog)
        self._camera_info_sent = False  # driver ros2 with an image topic: CameraInfo goes with the first frame
        if params.driver == "ros2" and params.ros2.image_topic:  # the robot's camera is the camera source
            self.outputs += [self.keys.camera_info, self.keys.frame, self.keys.image]
        self._states_saved = 1  # Pioneer: states already in the state file's track (x0 is in the state)
        self._held = None  # the command being held until the next one (or the timeout)
        self._restored = False  # restarted mid-run from the state file
        self.tick_period_s = self.dt
        self._tick_phase, self._tick_i, self._last_cmd_time = "teach", 0, None
        self.watch = list(params.watch)
        self._lost: set[str] = set()
        self._watchdog = "running"
        self._lag = max(1, math.ceil(params.command_timeout_s / self.dt))
        self._view_sent: dict[int, float] = {}  # step -> when its view left (frame-to-command latency)
        self._latency = LatencyHistogram()  # the run's frame-to-command latencies, constant memory
        self._run_started: float | None = None  # monotonic time of the first run tick (since the last start)
        self.stops = self.resumes = 0  # watchdog changes to stopped / running (in the state file)
        if params.state_file and Path(params.state_file).is_file():
            self._restore(json.loads(Path(params.state_file).read_text(encoding="utf-8")))

    def on_start(self) -> list:
        self.driver.open()
        out = self._scenario_message()
        if self._restored:  # a driver restarted mid-run: stopped until commands come
            self._run_started = time.monotonic()
            out += self._watch("stopped", f"driver restarted at step {self.step}: waiting for commands", None)
        return out

    def _command(self, message: ArmCommandMessage | PioneerCommandMessage) -> list:
        if message.hold:  # a stop request: always honoured, at once
            self.command = None
            if self._held is None:
                return []
            self._held = self._zero(self._held)
            return self._watch("stopped", "the controller holds (lines lost, or features stale)", None)
        if message.step < self.step - self._lag:
            self.stale_commands += 1
            log.warning("simulator: ignored a command for step %d at step %d (older than the %g s "
                        "timeout; %d so far)", message.step, self.step, self.params.command_timeout_s,
                        self.stale_commands)
            return []
        self._last_cmd_time = time.monotonic()
        sent = self._view_sent.pop(message.step, None)
        if sent is not None:
            self._latency.add(self._last_cmd_time - sent)
        self.command = message
        return []

    def _status(self, st: ControllerStatus) -> list:
        self.last_error = st.error_norm
        if st.phase == "run" and (st.converged or st.mode == "stopped"):
            out = self._end(st.converged, st.status)
            self._persist()
            return out
        return []

    def _end(self, converged: bool, status: str, **timing) -> list:
        timing = {"stale_commands": self.stale_commands}
        if self._run_started is not None:
            timing["run_time_s"] = time.monotonic() - self._run_started
        if self._latency.count:  # since the driver's last start; to +-0.25 % (catavs.runtime.latency)
            timing.update(frame_to_command_p50_ms=self._latency.percentile(50) * 1e3,
                          frame_to_command_p99_ms=self._latency.percentile(99) * 1e3,
                          commanded_frames=self._latency.count)
        return super()._end(converged, status, **timing)

    def _zero(self, cmd):
        return cmd.model_copy(update={**dict.fromkeys(self.robot_spec.velocity_fields, 0.0), "step": self.step})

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
        """The driver's last act, before anything else stops: zero velocity applied and Watchdog
        "stopped" (reason "shutdown"); then the driver stopped and closed."""
        out = []
        if not self.finished:
            age = None if self._last_cmd_time is None else time.monotonic() - self._last_cmd_time
            out = self._watch("stopped", "shutdown", age)
            if self._held is not None:
                self._held = self._zero(self._held)
                out += self._apply(self._held)
            self.command = None
            self._persist()
        return out + super().on_stop()

    def tick(self) -> list:
        if self.finished:
            return []
        self.driver.read_state()
        if self._tick_phase == "teach":
            if self._tick_i < self.params.teach_frames:
                self._tick_i += 1
                return self._view(self._tick_i - 1, "teach")
            self._tick_phase = "run"
            self._run_started = time.monotonic()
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
        done = self._done(self.step)
        if done is not None:
            out += self._end(*done)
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

    # --- the driver's state on disk (restarts) -------------------------------------------------------
    def _persist(self) -> None:
        path = self.params.state_file
        if path is None:
            return
        state = {"step": self.step, "last_error": self.last_error, "finished": self.finished,
                 "watchdog": self._watchdog, "stale_commands": self.stale_commands, "stops": self.stops,
                 "resumes": self.resumes, self.robot_spec.name: self.plant.snapshot()}
        try:
            tmp = f"{path}.tmp"
            Path(tmp).write_text(json.dumps(state), encoding="utf-8")
            os.replace(tmp, path)
            track = getattr(self.plant, "states", None)  # the Pioneer's track, one line per applied step
            if track is not None and len(track) > self._states_saved:
                with open(f"{path}.states", "a", encoding="utf-8") as f:
                    f.writelines(json.dumps(x.tolist()) + "\n" for x in track[self._states_saved:])
                self._states_saved = len(track)
        except OSError as err:  # never at the cost of this tick's outputs (the watchdog's report)
            log.error("simulator: cannot save the robot's state to %s: %s", path, err)

    def _restore(self, state: dict) -> None:
        path = self.params.state_file
        try:
            self.step, self.last_error = int(state["step"]), float(state["last_error"])
            self.finished, self.stale_commands = bool(state["finished"]), int(state.get("stale_commands", 0))
            self.stops, self.resumes = int(state.get("stops", 0)), int(state.get("resumes", 0))
            snap = state[self.robot_spec.name]
            if getattr(self.plant, "states", None) is None:
                self.plant.restore(snap)
            else:  # a plant that keeps its track of states (the Pioneer's): the track file too
                self.plant.restore(snap, _track(Path(f"{path}.states")))
                self._states_saved = len(self.plant.states)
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
