"""The stages of a closed loop, one class each, with no transport: what the one in-process loop
(:mod:`.loop`, the robots' sides in :mod:`catavs.runner`) chains and the services
(:mod:`catavs.services`) wrap one per process. Data flows one way: camera -> tracker ->
features -> controller -> plant (simulator), the plant's pose closing the loop into the camera.

* :mod:`.streams`: the random streams of a run (render noise, model errors), one per stage, so a
  run split across processes draws the same numbers as in one process.
* :mod:`.camera`: render the scene at a pose (:class:`CameraStage`).
* :mod:`.tracking`: images to edge sites per line, or dot centres (:class:`TrackerStage`).
* :mod:`.estimate`: sites or dots to s with covariance and validity (:class:`FeatureStage`).
* :mod:`.arm`, :mod:`.pioneer`: the task set-up, controller and plant of each robot (the plants
  own the robot's state, its snapshot and the end-of-run rule).
* :mod:`.driver`: the robot side behind the real-time driver (simulated, or ROS 2).
* :mod:`.loop`: the loop itself, teaching, the first-frame initialisation, the image chain.
"""
