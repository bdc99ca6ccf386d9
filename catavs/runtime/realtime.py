"""The summary of a real-time run read back from its recording (``driver: ros2``, deployments):
in real time the steps before the first command, and those the watchdog held, carry no command,
so the lock-step reader (:func:`catavs.recording.runs.result_from_recording`) does not apply.

What it reports: the run's end (converged, steps, status, final |s - s*|, the driver's timing),
``run_time_s`` (the driver's wall-clock s from its first run tick to the end, since its last
start; None in older recordings: a real robot moves in physical time, so this, not the driver's
step count, is what compares with a lock-step run's steps x dt when the loop ran slower than its
rate), the watchdog's stops, and the final error of the robot's true pose (arm: translation m and
rotation deg of the moving frame from its desired pose; Pioneer: y - y* and theta from its last
state), from ``sim/pose`` and ``sim/state``.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import TypeAdapter

from catavs.errors import RecordingError
from catavs.recording import pipeline_keys, read_run
from catavs.runner.robots import robot_for
from catavs.scenario import Scenario

__all__ = ["realtime_summary"]


def realtime_summary(path: str | Path) -> dict:
    """One dict (module docstring); RecordingError when ``path`` holds no finished run."""
    by_topic: dict[str, list] = {}
    for m in read_run(path):
        by_topic.setdefault(m.topic, []).append(m.data)
    scen = [d for ms in by_topic.values() for d in ms if "scenario_json" in d]
    if not scen:
        raise RecordingError(f"{path}: no scenario message: not a run recording")
    sc = TypeAdapter(Scenario).validate_json(scen[0]["scenario_json"])
    robot = robot_for(sc).name
    keys = pipeline_keys(robot)
    ends = by_topic.get(keys.end, [])
    if not ends:
        raise RecordingError(f"{path}: the run did not end (no {keys.end} message)")
    end = ends[-1]
    watchdog = by_topic.get(keys.watchdog, [])
    out = {"scenario": sc.name, "kind": robot, "realtime": True,
           "converged": bool(end["converged"]), "status": end["status"], "iterations": int(end["steps"]),
           "final_feature_error": end["final_feature_error"],
           "stale_commands": end.get("stale_commands"), "frame_to_command_p50_ms": end.get("frame_to_command_p50_ms"),
           "frame_to_command_p99_ms": end.get("frame_to_command_p99_ms"),
           "watchdog_stops": sum(1 for w in watchdog if w["state"] == "stopped"), "run_time_s": end.get("run_time_s")}
    out.update(robot_for(sc).final_errors(sc, by_topic, keys, path))
    return out
