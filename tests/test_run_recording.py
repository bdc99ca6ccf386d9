"""A simulation run written to MCAP can be analysed without the code."""

from __future__ import annotations

import json

from catavs.recording import read_messages, read_run, sim_topics
from catavs.recording.runs import write_run
from catavs.runner import simulate
from catavs.scenario import load_scenario, parse_scenario
from catavs.schemas import FeaturesMessage, ScenarioMessage


def _short(name: str):
    sc = load_scenario(name)
    if sc.kind == "arm":
        return sc.model_copy(update={"control": sc.control.model_copy(update={"max_steps": 40})})
    return sc.model_copy(update={"distance_m": 0.4})


def test_arm_run_round_trips(tmp_path):
    result = simulate(_short("arm-eye-in-hand"), "exact")
    path = tmp_path / "run.mcap"
    counts = write_run(result, path)
    topics = sim_topics("arm")
    n = result.t_s.size
    view = {t: c for t, c in counts.items() if "/view/" in t}  # the viewer's topics: tests/test_view.py
    assert {t: c for t, c in counts.items() if t not in view} == {
        topics.scenario: 1, topics.features: n, topics.command: n, topics.pose: n, topics.state: n}
    scen = list(read_messages(path, topics.scenario, ScenarioMessage))
    assert len(scen) == 1
    # the recorded scenario is the scenario: it re-validates and equals the one run
    assert parse_scenario(json.loads(scen[0].scenario_json)) == result.scenario
    feats = list(read_messages(path, topics.features, FeaturesMessage))
    assert [m.step for m in feats] == list(range(n))
    assert feats[-1].s == tuple(result.s[-1].tolist())
    times = [m.log_time_ns for m in read_run(path, [topics.features])]
    assert times == sorted(times) and all(isinstance(t, int) for t in times)


def test_pioneer_run_counts(tmp_path):
    result = simulate(_short("pioneer-para"), "exact")
    counts = write_run(result, tmp_path / "p.mcap")
    assert counts[sim_topics("pioneer").features] == result.t_s.size > 0
