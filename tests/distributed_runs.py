"""Test helper: a built-in scenario with control fields changed, written to a file; the lock-step
run of a scenario file through the services (camera, tracker, features, controller, simulator,
recorder: ``catavs up``'s default launch) recorded to MCAP; and the check that such a run is the
in-process one (``catavs sim --features image``), step for step, to 1e-9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent


def scenario_file(tmp_path: Path, base: str, **control) -> Path:
    """The built-in scenario ``base`` with ``control`` fields replaced, as ``tmp_path/<name>.yaml``
    (its name says what changed)."""
    data = yaml.safe_load((ROOT / f"catavs/scenarios/{base}.yaml").read_text())
    data["name"] = f"{base}-{'-'.join(str(v) for v in control.values())}"
    data["control"] = {**(data.get("control") or {}), **control}
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_services(tmp_path: Path, scenario: str | Path, robot: str = "arm", during=None, timeout_s: float = 900):
    """The lock-step run of ``scenario`` through the services in their own namespace, recorded to
    ``tmp_path/run.mcap``: (the run, the recording's path)."""
    from catavs.runtime.launch import default_launch
    from catavs.runtime.run import run_launch

    rec = tmp_path / "run.mcap"
    launch = default_launch(str(scenario), record=str(rec))
    launch = launch.model_copy(update={"namespace": f"test-{tmp_path.name}"})
    return run_launch(launch, robot, during=during, log_dir=tmp_path / "logs", timeout_s=timeout_s), rec


def assert_same_run(dist, ref, s_star: bool = False) -> None:
    """``dist`` (a run read back from its recording) is ``ref`` (the in-process run): the features,
    the applied twists (and ``s_star``: the taught features) to 1e-9, the same number of steps."""
    assert dist.s.shape == ref.s.shape
    np.testing.assert_allclose(dist.s, ref.s, rtol=0, atol=1e-9)
    if s_star:
        np.testing.assert_allclose(dist.s_star, ref.s_star, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dist.twist_applied, ref.twist_applied, rtol=0, atol=1e-9)
    assert dist.summary()["iterations"] == ref.summary()["iterations"]
