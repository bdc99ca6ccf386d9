"""What the services share: their parameters (pydantic, closed: an unknown parameter is an error),
the scenario they serve, and its keys."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from catavs.recording import PipelineKeys, pipeline_keys
from catavs.scenario import ArmScenario, PioneerScenario, load_scenario
from catavs.schemas import Timestamp

__all__ = ["ServiceParams", "frame_image", "robot_of", "sim_time"]


class ServiceParams(BaseModel):
    """Parameters every pipeline service takes: the scenario (built-in name or YAML path) and the
    seed of the run (default: the scenario's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: str = Field("arm-eye-in-hand", description="Built-in scenario name or YAML path.")
    seed: int | None = Field(None, ge=0, description="Seed of the run (default: the scenario's).")

    def load(self) -> tuple[ArmScenario | PioneerScenario, int, PipelineKeys]:
        sc = load_scenario(self.scenario)
        return sc, (sc.seed if self.seed is None else self.seed), pipeline_keys(robot_of(sc))


def robot_of(scenario: ArmScenario | PioneerScenario) -> str:
    return "arm" if isinstance(scenario, ArmScenario) else "pioneer"


def sim_time(step: int, dt_s: float) -> Timestamp:
    """The simulation time of control step ``step``."""
    return Timestamp.from_ns(int(round(step * dt_s * 1e9)))


def frame_image(message, max_size_px: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) uint8 of a RawImage (mono8, bgr8, rgb8) or CompressedImage message. ``max_size_px``
    (width, height): a larger image is refused before decoding
    (:class:`catavs.image.header.ImageTooLarge`; PNG/JPEG sizes read from their headers)."""
    import cv2

    from catavs.image.header import ImageTooLarge, check_compressed_size
    from catavs.schemas import CompressedImage

    if max_size_px is not None and not isinstance(message, CompressedImage) and (
            message.width > max_size_px[0] or message.height > max_size_px[1]):
        raise ImageTooLarge(f"{message.width} x {message.height} px, more than the camera's "
                            f"{max_size_px[0]} x {max_size_px[1]}")
    if isinstance(message, CompressedImage):
        if max_size_px is not None:
            check_compressed_size(message.data, *max_size_px)
        img = cv2.imdecode(np.frombuffer(message.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"the {message.format} image does not decode")
        return img
    channels = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3}.get(message.encoding)
    if channels is None:
        raise ValueError(f"image encoding {message.encoding!r}: the tracker reads mono8, bgr8 or rgb8")
    rows = np.frombuffer(message.data, np.uint8).reshape(message.height, message.step)
    img = rows[:, : message.width * channels].reshape(message.height, message.width, channels)
    if channels == 1:
        return img[..., 0]
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if message.encoding == "bgr8" else cv2.COLOR_RGB2GRAY)
