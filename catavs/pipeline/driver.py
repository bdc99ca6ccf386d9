"""The robot side of the loop, one interface for every robot: apply a velocity, read the state,
stop, keep alive. The simulator implements it here (:class:`SimulatedArmDriver`,
:class:`SimulatedPioneerDriver`, no I/O); a ROS 2 robot implements it over rmw_zenoh
(:mod:`catavs.ros2.driver`). The simulator service (``services/simulator.py``, in real
time ``services/realtime_driver.py``) drives whichever one its ``driver`` parameter names.

Velocities: the arm's is the controller's twist ``(v, w)`` (6,) (camera frame eye-in-hand, base
frame eye-to-hand; m/s, rad/s); the Pioneer's is ``(v, omega)`` (2,) (m/s, rad/s). What comes back
is the velocity applied (after the robot's limits) and which limits acted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from catavs.sim.pioneer import SimulatedPioneer

from .arm import ArmPlant
from .pioneer import PioneerPlant

__all__ = ["DriverStep", "RobotDriver", "SimulatedArmDriver", "SimulatedPioneerDriver"]


@dataclass(frozen=True)
class DriverStep:
    """One applied command: the velocity applied, shape (6,) arm / (2,) Pioneer, and the limits
    that acted."""

    applied: np.ndarray
    velocity_limited: bool = False
    position_limited: bool = False
    near_singular: bool = False
    wheel_limited: bool = False


class RobotDriver(Protocol):
    """What the simulator service needs from a robot."""

    kind: str  # "simulator" or "ros2"

    def open(self) -> None:
        """Connect to the robot (called once the service runs)."""

    def apply_velocity(self, velocity: np.ndarray, dt_s: float) -> DriverStep:
        """Command ``velocity`` for the next ``dt_s`` seconds."""

    def read_state(self) -> np.ndarray:
        """The robot's latest state: joints (6,) rad, or (x m, y m, theta rad); also brings the
        model the simulator computes views and poses from up to date."""

    def stop(self) -> None:
        """Zero velocity now (the run ended, the service stops)."""

    def keep_alive(self) -> bool:
        """True while the robot answers (its state is fresh)."""

    def close(self) -> None:
        """Disconnect."""


class _Simulated:
    """What every simulated robot does alike: nothing to connect, always alive, no momentum (it
    stops when no velocity is applied)."""

    kind = "simulator"

    def open(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def keep_alive(self) -> bool:
        return True

    def close(self) -> None:
        pass


class SimulatedArmDriver(_Simulated):
    """The simulated arm (:class:`~catavs.pipeline.arm.ArmPlant`): moves when told, always alive."""

    def __init__(self, plant: ArmPlant) -> None:
        self.plant = plant

    def apply_velocity(self, velocity: np.ndarray, dt_s: float) -> DriverStep:
        a = self.plant.apply(np.asarray(velocity, float).reshape(6), dt_s)
        return DriverStep(a.twist_vw, a.velocity_limited, a.position_limited, a.near_singular)

    def read_state(self) -> np.ndarray:
        q = self.plant.joint_state()
        return q if q is not None else self.plant.T_world_camera()[:3, 3]


class SimulatedPioneerDriver(_Simulated):
    """The simulated Pioneer: the :class:`~catavs.pipeline.pioneer.PioneerPlant`'s robot
    (:class:`~catavs.sim.pioneer.SimulatedPioneer`, wheel limits), moved here; the plant books the
    steps (:meth:`~catavs.pipeline.pioneer.PioneerPlant.account`)."""

    def __init__(self, plant: PioneerPlant) -> None:
        self.plant = plant

    @property
    def robot(self) -> SimulatedPioneer:
        """The plant's unicycle (a restored plant has a new one)."""
        return self.plant.robot

    def apply_velocity(self, velocity: np.ndarray, dt_s: float) -> DriverStep:
        v, omega = np.asarray(velocity, float).reshape(2)
        rep = self.robot.step(v, omega, dt_s)
        return DriverStep(np.array([rep.applied_v[0], rep.applied_omega[0]]), wheel_limited=bool(rep.wheel_limited[0]))

    def read_state(self) -> np.ndarray:
        return self.robot.state[0]
