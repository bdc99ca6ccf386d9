"""Every built-in scenario, in every measurement mode, gives the results recorded before the
house refactor (issue #10): same step count and status, final errors equal to 1e-9.

The references in ``tests/data/reference_summaries.json`` were written by this file from main at
c74060c (``python tests/test_reference_summaries.py --write``); regenerate them only for a change
that is meant to alter a run, and say so in its commit.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

REFERENCE = Path(__file__).parent / "data" / "reference_summaries.json"
SCENARIOS = ["arm-eye-in-hand", "arm-eye-to-hand", "arm-eye-to-hand-miscalibrated",
             "pioneer-experiment", "pioneer-hyper", "pioneer-para"]
MODES = ["exact", "sampled", "image"]
EXACT_KEYS = ("converged", "status", "tracking_losses", "iterations", "interaction_rank",
              "saturated_steps", "limits_hit", "twist_mismatch_steps")


def summary_of(scenario: str, mode: str) -> dict:
    from catavs.runner import simulate
    from catavs.scenario import load_scenario

    return simulate(load_scenario(scenario), mode, None, None).summary()


def _cases():
    for s in SCENARIOS:
        for m in MODES:
            marks = [pytest.mark.slow] if m == "image" else []
            yield pytest.param(s, m, marks=marks, id=f"{s}-{m}")


@pytest.mark.parametrize("scenario,mode", list(_cases()))
def test_a_built_in_run_gives_the_recorded_reference(scenario, mode):
    ref = json.loads(REFERENCE.read_text())[f"{scenario}/{mode}"]
    got = summary_of(scenario, mode)
    assert set(got) >= set(ref), f"summary lost keys: {sorted(set(ref) - set(got))}"
    for key, want in ref.items():
        have = got[key]
        if key in EXACT_KEYS or not isinstance(want, float):
            assert have == want, f"{key}: {have!r} != reference {want!r}"
        else:
            assert math.isclose(have, want, rel_tol=1e-9, abs_tol=1e-9), f"{key}: {have!r} != reference {want!r}"


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    refs = {f"{s}/{m}": summary_of(s, m) for s in SCENARIOS for m in MODES}
    REFERENCE.write_text(json.dumps(refs, indent=1, sort_keys=True) + "\n")
    print(f"wrote {len(refs)} references to {REFERENCE}")
