"""features: edge sites (or dots) to s = (B3, B4) per line with covariance and validity, and the
fitted unit normal n per line (the ``sphere`` set's input, defined at n_z = 0 too), through the
scenario's estimated camera (:class:`catavs.pipeline.estimate.FeatureStage`)."""

from __future__ import annotations

import numpy as np

from catavs.pipeline.estimate import FeatureStage
from catavs.pipeline.tracking import DotTracks, LineTracks
from catavs.runner.robots import robot_for
from catavs.runtime.service import Service
from catavs.scenario import Scenario, cameras
from catavs.schemas import Dots, EdgeSites, FeatureEstimate

from .common import ServiceParams

__all__ = ["FeaturesParams", "FeaturesService", "tracks_from_message"]


class FeaturesParams(ServiceParams):
    pass


def tracks_from_message(message: EdgeSites | Dots) -> LineTracks | DotTracks:
    """The tracker stage's output a message carries."""
    return (DotTracks if isinstance(message, Dots) else LineTracks)(*message.to_tracks())


class FeaturesService(Service):
    name = "features"

    def __init__(self, params: FeaturesParams, scenario: Scenario | None = None) -> None:
        sc, _, self.keys = params.load(scenario)
        setup = robot_for(sc).image_setup(sc)
        self.stage = FeatureStage(cameras(sc)[1], setup.me_config, setup.pairs)
        self._figures: dict[str, float] = {}
        if setup.n_dots is None and setup.me_config.kernels == "compiled":  # compiled before liveliness
            from catavs.image.me_conic_jit import warm_up

            self._figures["kernel_compile_s"] = warm_up()
        self.inputs = [(self.keys.tracker_all, (EdgeSites, Dots))]
        self.outputs = [self.keys.estimate]

    def figures(self) -> dict[str, float]:
        return self._figures

    def handle(self, key: str, message: EdgeSites | Dots) -> list:
        est = self.stage.estimate(tracks_from_message(message))
        ok = est.valid
        known = not np.isnan(est.cov_s).all()
        cov = tuple(np.where(ok[:, None, None], est.cov_s, 0.0).reshape(-1).tolist()) if known else ()
        normals = {}
        if est.n is not None and est.n_valid is not None:  # the fitted normals (the sphere set's input)
            n_ok = np.asarray(est.n_valid, bool)
            normals = {"n": np.where(n_ok[:, None], est.n, 0.0).reshape(-1).tolist(), "n_valid": n_ok.tolist()}
        return [(self.keys.estimate, FeatureEstimate(
            timestamp=message.timestamp, step=message.step, phase=message.phase, capture_ns=message.capture_ns,
            s=np.where(ok[:, None], est.s, 0.0).reshape(-1).tolist(), covariance=cov, valid=ok.tolist(),
            **normals))]
