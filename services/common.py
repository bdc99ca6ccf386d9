"""What the services share: their parameters (pydantic, closed: an unknown parameter is an error),
the scenario they serve, and its keys."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from catavs.recording import PipelineKeys, pipeline_keys
from catavs.runner.robots import robot_of
from catavs.scenario import ArmScenario, PioneerScenario, load_scenario
from catavs.schemas import Timestamp

__all__ = ["ServiceParams", "robot_of", "sim_time"]


class ServiceParams(BaseModel):
    """Parameters every pipeline service takes: the scenario (built-in name or YAML path) and the
    seed of the run (default: the scenario's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: str = Field("arm-eye-in-hand", description="Built-in scenario name or YAML path.")
    seed: int | None = Field(None, ge=0, description="Seed of the run (default: the scenario's).")

    def load(self, scenario: ArmScenario | PioneerScenario | None = None
             ) -> tuple[ArmScenario | PioneerScenario, int, PipelineKeys]:
        """``(scenario, seed, keys)`` the service serves. ``scenario``: a constructed scenario (a
        service built from objects: reprocess, tests), else the one ``self.scenario`` names, parsed
        here, at the edge (a user's built-in name or YAML path)."""
        sc = load_scenario(self.scenario) if scenario is None else scenario
        return sc, (sc.seed if self.seed is None else self.seed), pipeline_keys(robot_of(sc))


def sim_time(step: int, dt_s: float) -> Timestamp:
    """The simulation time of control step ``step``."""
    return Timestamp.from_ns(int(round(step * dt_s * 1e9)))
