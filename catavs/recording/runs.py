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
from catavs.errors import RecordingError
from catavs.runner.arm import ArmRunResult
from catavs.runner.pioneer import PioneerRunResult
from catavs.runner.robots import robot_for, robot_of
from catavs.scenario import Scenario, scenario_to_json
from catavs.schemas import (
    FeaturesMessage,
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
        robot_for(result.scenario).write_steps(rec, topics, result)
        return rec.counts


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
    return robot_for(sc).read_result(sc, scen[0].seed, msgs, keys, end, S, s_star, T, losses)


