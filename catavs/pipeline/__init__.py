"""The stages of a closed loop, one class each, with no transport: what the in-process runners
(:mod:`catavs.runner`) chain in a loop and the services (:mod:`catavs.services`) wrap one per
process. Data flows one way: camera -> tracker -> features -> controller -> plant (simulator),
the plant's pose closing the loop into the camera.

* :mod:`.streams`: the random streams of a run (render noise, model errors), one per stage, so a
  run split across processes draws the same numbers as in one process.
* :mod:`.camera`: render the scene at a pose (:class:`CameraStage`).
* :mod:`.tracking`: images to edge sites per line, or dot centres (:class:`TrackerStage`).
* :mod:`.estimate`: sites or dots to s with covariance and validity (:class:`FeatureStage`).
* :mod:`.arm`, :mod:`.pioneer`: the task set-up, controller and plant of each robot.
"""
