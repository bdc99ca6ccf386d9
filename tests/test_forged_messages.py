"""Forged messages on one host (issue 12, item 5): a command with step 10**9 counted as fresh
forever; a forged ControllerStatus ended a run; forged teach frames made the simulator render
extra views. Now a command or run status for a step whose view was not sent is refused, a teach
answer is taken only for the teach view being waited on, and the controller takes teach frames
only before the run starts. (Who may publish at all is the router's ACL: docs/security.md.)"""

from __future__ import annotations

import numpy as np
import pytest

from catavs.schemas import ControllerStatus, FeatureEstimate, Timestamp, View
from services.controller import ArmControllerService, ControllerParams
from services.simulator import SimulatorParams, SimulatorService
from tests.test_watchdogs import _cmd, _of, _running_sim
from tests.test_watchdogs import clock as clock  # noqa: PLC0414  (the fixture, re-exported for pytest)

TS = Timestamp.from_ns(0)


def _status(step: int, phase: str = "run", converged: bool = False) -> ControllerStatus:
    return ControllerStatus(timestamp=TS, step=step, phase=phase, mode="servo", error_norm=0.0, gain=0.1,
                            converged=converged, status="forged" if converged else "ok")


def test_a_command_from_the_future_never_moves_the_robot(clock):
    sim = _running_sim()
    sim.handle("", _cmd(10**9))
    clock[0] += 0.01
    out = sim.tick()
    assert sim.future_messages == 1
    assert not any(m.applied_v_x for m in _of(out, type(_cmd(0))))  # nothing applied: no fresh command


def test_a_forged_converged_status_does_not_end_a_realtime_run(clock):
    sim = _running_sim()
    assert sim.handle("", _status(10**6, converged=True)) == [] and not sim.finished
    assert sim.future_messages == 1


def test_forged_teach_answers_render_nothing_in_lockstep():
    sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand", teach_frames=2))
    first = _of(sim.on_start(), View)
    assert [(v.phase, v.step) for v in first] == [("teach", 0)]
    assert _of(sim.handle("", _status(0, "teach")), View)[0].step == 1
    for step in (0, 5, 400):  # forged or repeated teach answers: not the one awaited
        assert sim.handle("", _status(step, "teach")) == []
    assert sim.duplicates == 3
    assert _of(sim.handle("", _status(1, "teach")), View)[0].phase == "run"
    assert sim.handle("", _status(0, "teach")) == []  # the teach phase is over


def test_the_controller_takes_teach_frames_only_before_the_run():
    c = ArmControllerService(ControllerParams(scenario="arm-eye-in-hand", s_star="scenario"))
    s = c.predicted_s_star().reshape(-1, 2)
    est = FeatureEstimate(timestamp=TS, step=0, phase="run", s=s.reshape(-1).tolist(), covariance=(),
                          valid=[True] * len(s))
    c.handle("", est)
    with pytest.raises(ValueError, match="after the run started"):
        c.handle("", est.model_copy(update={"phase": "teach"}))
    assert np.array_equal(c.s_star, s.reshape(-1))
