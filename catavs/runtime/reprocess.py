"""Re-run pipeline stages offline on a recording and compare with what it recorded.

``from_stage = "tracker"``: the recorded camera stream (FrameInfo, images) goes through the tracker
and the feature services' own ``handle`` (the code the running services execute, no Zenoh), in the
order it was recorded; ``"features"``: the recorded edge sites / dots go through the feature
service. Each FeatureEstimate produced is compared with the recorded one of the same phase and
step: identical means equal s, validity and covariance, bit for bit. The stages are deterministic,
so a recording replays to identical features. Damaged messages are skipped and counted
(``skipped_bad``), never fatal to the file.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from catavs.errors import RecordingError
from catavs.recording import pipeline_keys, recorded_messages
from catavs.runner.robots import robot_of
from catavs.scenario import parse_scenario
from catavs.schemas import FeatureEstimate, ScenarioMessage

from .registry import ServiceRegistry

__all__ = ["reprocess"]


def reprocess(path: str | Path, services: ServiceRegistry, from_stage: str = "tracker",
              progress: Callable[[int, int], None] | None = None) -> dict:
    """Summary: frames re-run, identical, max |s - s_recorded|, validity differences. ``services``
    (:data:`catavs.services.REGISTRY`) builds the tracker and the features services from the
    recorded scenario and seed."""
    if from_stage not in ("tracker", "features"):
        raise RecordingError(f"--from {from_stage!r}: use tracker or features")
    bad: Counter = Counter()
    items = list(recorded_messages(path, bad=bad))
    scen = next((m for _, _, m in items if isinstance(m, ScenarioMessage)), None)
    if scen is None:
        raise RecordingError(f"{path}: no scenario message: not a run recording")
    try:  # the recorded scenario, parsed as a scenario file is (the services get the object, no file)
        sc = parse_scenario(json.loads(scen.scenario_json), f"{path}: the recorded scenario")
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{path}: the recorded scenario is not JSON ({exc})") from None
    keys = pipeline_keys(robot_of(sc))
    tracker = services.make_service("tracker", {"seed": scen.seed}, scenario=sc)
    features = services.make_service("features", {"seed": scen.seed}, scenario=sc)
    recorded = {(m.phase, m.step): m for t, _, m in items if t == keys.estimate and isinstance(m, FeatureEstimate)}
    feed = [(t, m) for t, _, m in items
            if (t.startswith(keys.camera_all[:-1]) if from_stage == "tracker" else t.startswith(keys.tracker_all[:-1]))
            and m is not None]
    if not feed:
        raise RecordingError(f"{path}: nothing to re-run from the {from_stage} (no "
                             f"{'camera' if from_stage == 'tracker' else 'tracker'} messages recorded)")
    frames = identical = validity = 0
    worst = 0.0
    missing = 0
    for i, (topic, m) in enumerate(feed):
        mids = tracker.handle(topic, m) if from_stage == "tracker" else [(topic, m)]
        for key, out in mids:
            for _, est in features.handle(key, out):
                frames += 1
                ref = recorded.get((est.phase, est.step))
                if ref is None:
                    missing += 1
                    continue
                same_valid = est.valid == ref.valid
                validity += not same_valid
                if same_valid:
                    worst = max(worst, float(np.max(np.abs(np.subtract(est.s, ref.s)), initial=0.0)))
                identical += (est.s == ref.s and same_valid and est.covariance == ref.covariance)
        if progress is not None:
            progress(i + 1, len(feed))
    return {"file": str(path), "from": from_stage, "frames": frames, "identical": identical,
            "max_abs_ds": worst, "validity_differs": validity, "not_recorded": missing,
            "recorded_estimates": len(recorded), "skipped_bad": sum(bad.values()),
            "skipped_bad_by_reason": dict(bad)}
