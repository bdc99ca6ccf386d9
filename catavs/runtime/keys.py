"""The topics of the distributed pipeline of one robot (``catavs/<robot>/<subsystem>/<stream>``).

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
==========================================  =====================================  ==============

The ``sim/{scenario,pose,state,command}`` and ``controller/features`` topics are those of an
in-process run's recording (:func:`catavs.recording.sim_topics`): both read back the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

from catavs.recording import sim_topics

from .config import topic

__all__ = ["PipelineKeys", "pipeline_keys"]


@dataclass(frozen=True)
class PipelineKeys:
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


def pipeline_keys(robot: str) -> PipelineKeys:
    """The keys of ``robot`` ("arm" or "pioneer")."""
    sim = sim_topics(robot)
    return PipelineKeys(
        robot=robot, scenario=sim.scenario, view=topic(robot, "sim", "view"), pose=sim.pose,
        state=sim.state, command=sim.command, end=topic(robot, "sim", "end"),
        watchdog=topic(robot, "sim", "watchdog"),
        camera_info=topic(robot, "camera", "info"), frame=topic(robot, "camera", "frame"),
        image=topic(robot, "camera", "image"), camera_all=f"catavs/{robot}/camera/*",
        sites=topic(robot, "tracker", "sites"), dots=topic(robot, "tracker", "dots"),
        tracker_all=f"catavs/{robot}/tracker/*", estimate=topic(robot, "features", "s"),
        controller_features=sim.features, controller_command=topic(robot, "controller", "command"),
        controller_status=topic(robot, "controller", "status"), controller_all=f"catavs/{robot}/controller/*",
    )
