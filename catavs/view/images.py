"""Images and annotations for the viewer, scaled: what the live view sends instead of full frames.

A frame scaled by ``scale`` maps a pixel coordinate ``x`` (origin at the top-left corner of the
top-left pixel, as Foxglove's annotations) to ``scale * x``; the camera matrix scales its first two
rows. JPEG frames are decoded, resized (``cv2.INTER_AREA``) and re-encoded; raw frames resized.
"""

from __future__ import annotations

import cv2
import numpy as np

from catavs.schemas.runtime import BYTES_PER_PIXEL, CompressedImage, RawImage

__all__ = ["scale_annotations", "scale_calibration", "scale_image"]


def scale_image(image: CompressedImage | RawImage, scale: float, jpeg_quality: int = 75):
    """``image`` resized by ``scale`` (1: unchanged), same format and encoding."""
    if scale == 1.0:
        return image
    if isinstance(image, CompressedImage):
        if image.format not in ("jpeg", "png"):
            return image
        pixels = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if pixels is None:
            return image
        small = cv2.resize(pixels, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if image.format == "jpeg" else []
        ok, buf = cv2.imencode(".jpg" if image.format == "jpeg" else ".png", small, params)
        return image.model_copy(update={"data": buf.tobytes()}) if ok else image
    bpp = BYTES_PER_PIXEL[image.encoding]
    if image.encoding not in ("mono8", "8UC1", "rgb8", "bgr8", "8UC3", "rgba8", "bgra8"):
        return image
    rows = np.frombuffer(image.data, np.uint8).reshape(image.height, image.step)[:, : image.width * bpp]
    pixels = rows.reshape(image.height, image.width, bpp)
    small = cv2.resize(pixels, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    h, w = small.shape[:2]
    return RawImage(timestamp=image.timestamp, frame_id=image.frame_id, width=w, height=h,
                    encoding=image.encoding, step=w * bpp, data=np.ascontiguousarray(small).tobytes())


def scale_annotations(data: dict, scale: float, decimals: int | None = None) -> dict:
    """A ``foxglove.ImageAnnotations`` dict with positions and sizes scaled for a scaled image;
    point coordinates rounded to ``decimals`` (None: not rounded; the live view sends 0.1 px)."""
    if scale == 1.0 and decimals is None:
        return data
    for points in data["points"]:
        if decimals is None:
            points["points"] = [{"x": p["x"] * scale, "y": p["y"] * scale} for p in points["points"]]
        else:
            points["points"] = [{"x": round(p["x"] * scale, decimals), "y": round(p["y"] * scale, decimals)}
                                for p in points["points"]]
    for circle in data["circles"]:
        circle["position"] = {"x": circle["position"]["x"] * scale, "y": circle["position"]["y"] * scale}
        circle["diameter"] *= scale
    for text in data["texts"]:
        text["position"] = {"x": text["position"]["x"] * scale, "y": text["position"]["y"] * scale}
    return data


def scale_calibration(data: dict, scale: float) -> dict:
    """A ``foxglove.CameraCalibration`` dict for the image scaled by ``scale``."""
    if scale == 1.0:
        return data
    K, P = list(data["K"]), list(data["P"])
    for i in range(6):
        K[i] *= scale
    for i in range(8):
        P[i] *= scale
    data.update(K=K, P=P, width=round(data["width"] * scale), height=round(data["height"] * scale))
    return data
