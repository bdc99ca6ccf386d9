"""THE table of topics of one robot (``catavs/<robot>/<subsystem>/<stream>``), for the distributed
pipeline and for the recordings of in-process runs (valid Zenoh key expressions both).

==========================================  =====================================  ==============
key                                         message                                published by
==========================================  =====================================  ==============
``catavs/<r>/sim/scenario``                 catavs.Scenario (once)                 simulator
``catavs/<r>/sim/view``                     catavs.View                            simulator
``catavs/<r>/sim/pose``                     foxglove.PoseInFrame (true pose)       simulator
``catavs/<r>/sim/state``                    catavs.ArmState / catavs.PioneerState  simulator
``catavs/<r>/sim/command``                  the command as executed (applied)      simulator
``catavs/<r>/sim/end``                      catavs.RunEnd                          simulator
``catavs/<r>/sim/watchdog``                 catavs.Watchdog (robot stopped/running) simulator
``catavs/<r>/camera/info``                  catavs.CameraInfo                      camera
``catavs/<r>/camera/frame``                 catavs.FrameInfo                       camera
``catavs/<r>/camera/image``                 foxglove.RawImage / CompressedImage    camera
``catavs/<r>/tracker/sites``                catavs.EdgeSites                       tracker
``catavs/<r>/tracker/dots``                 catavs.Dots                            tracker
``catavs/<r>/features/s``                   catavs.FeatureEstimate                 features
``catavs/<r>/controller/features``          catavs.Features (s, s*, error)         controller
``catavs/<r>/controller/command``           catavs.ArmCommand / PioneerCommand     controller
``catavs/<r>/controller/status``            catavs.ControllerStatus                controller
``catavs/<r>/controller/depth``             catavs.DepthEstimate                   controller
==========================================  =====================================  ==============

An in-process run's recording (:func:`catavs.recording.runs.write_run`) writes the subset
:func:`sim_topics` names (``sim/{scenario,pose,state,command}``, ``controller/features``), taken
from this table: both read back the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ROBOTS", "PipelineKeys", "SimTopics", "pipeline_keys", "sim_topics"]

ROBOTS = ("arm", "pioneer")


@dataclass(frozen=True)
class PipelineKeys:
    """The keys of one robot (see the module's table); ``*_all`` are the wildcard of a subsystem."""

    robot: str
    scenario: str
    view: str
    pose: str
    state: str
    command: str
    end: str
    watchdog: str
    camera_info: str
    frame: str
    image: str
    camera_all: str
    sites: str
    dots: str
    tracker_all: str
    estimate: str
    controller_features: str
    controller_command: str
    controller_status: str
    controller_all: str
    depth: str


def _check_robot(robot: str) -> str:
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; expected one of {', '.join(ROBOTS)}")
    return robot


def pipeline_keys(robot: str) -> PipelineKeys:
    """The keys of ``robot`` ("arm" or "pioneer"; ValueError otherwise)."""
    r = f"catavs/{_check_robot(robot)}"
    return PipelineKeys(
        robot=robot, scenario=f"{r}/sim/scenario", view=f"{r}/sim/view", pose=f"{r}/sim/pose",
        state=f"{r}/sim/state", command=f"{r}/sim/command", end=f"{r}/sim/end", watchdog=f"{r}/sim/watchdog",
        camera_info=f"{r}/camera/info", frame=f"{r}/camera/frame", image=f"{r}/camera/image",
        camera_all=f"{r}/camera/*", sites=f"{r}/tracker/sites", dots=f"{r}/tracker/dots",
        tracker_all=f"{r}/tracker/*", estimate=f"{r}/features/s", controller_features=f"{r}/controller/features",
        controller_command=f"{r}/controller/command", controller_status=f"{r}/controller/status",
        controller_all=f"{r}/controller/*", depth=f"{r}/controller/depth",
    )


@dataclass(frozen=True)
class SimTopics:
    """Topic names of a simulation run of one robot: a subset of :class:`PipelineKeys`."""

    scenario: str  # ScenarioMessage, once at the start
    features: str  # FeaturesMessage, each step
    command: str  # ArmCommandMessage or PioneerCommandMessage, each step
    pose: str  # PoseInFrame: true camera pose (arm eye-in-hand), target pose (eye-to-hand), robot (pioneer)
    state: str  # ArmStateMessage or PioneerStateMessage, each step

    def as_dict(self) -> dict[str, str]:
        """``{"scenario": ..., "features": ..., ...}``."""
        return dict(self.__dict__)


def sim_topics(robot: str) -> SimTopics:
    """The topics a simulation run of ``robot`` ("arm" or "pioneer") writes, from
    :func:`pipeline_keys`: ``sim/scenario``, ``controller/features`` (s, s*, error) and
    ``sim/{command,pose,state}`` (the command as executed: commanded and applied)."""
    k = pipeline_keys(robot)
    return SimTopics(scenario=k.scenario, features=k.controller_features, command=k.command, pose=k.pose,
                     state=k.state)
