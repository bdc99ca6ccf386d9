"""Calibration files of unified-model (omnidirectional) cameras: read, write, turn into a scenario.

Two published formats:

* OpenCV ``cv::omnidir`` (the cv::FileStorage YAML or XML that ``cv::omnidir::calibrate``'s sample
  ``omni_calibration.cpp`` writes): ``camera_matrix`` (3x3, ``[[f_x, s, c_x], [0, f_y, c_y], [0, 0,
  1]]``), ``distortion_coefficients`` (1x4: k1, k2, p1, p2), ``xi`` (a number or a 1x1 matrix); the
  image size as ``image_width``/``image_height`` where the writer added them (the sample does not:
  then the caller gives it). Other writers' names ``K``, ``cameraMatrix``, ``D`` are accepted too.
  Read and written with OpenCV's own ``cv2.FileStorage``.
* Kalibr camchain YAML: ``cam0: {camera_model: omni, intrinsics: [xi, fu, fv, pu, pv],
  distortion_model: radtan | none, distortion_coeffs: [k1, k2, r1, r2], resolution: [w, h]}``
  (the first camera of the chain, or the one named). Other camera or distortion models (pinhole,
  ds, eucm, equidistant, ...) are refused: the unified model with radial-tangential distortion is
  what :class:`catavs.camera.CentralCamera` has.

Both give :class:`OmniCalibration`, whose numbers are the files' own (OpenCV's frame, ``f_y > 0``);
:meth:`OmniCalibration.camera_block` is the scenario ``camera`` block (``mirror: unified``), whose
camera is exactly the file's (:meth:`catavs.camera.CentralCamera.from_generalized_focal`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from catavs.camera import CentralCamera
from catavs.errors import CatavsError

__all__ = [
    "CalibrationFileError",
    "OmniCalibration",
    "read_calibration",
    "read_kalibr",
    "read_opencv",
    "write_kalibr",
    "write_opencv",
]


class CalibrationFileError(CatavsError):
    """A calibration file is missing, malformed, or of a model catavs does not have."""


@dataclass(frozen=True)
class OmniCalibration:
    """A unified-model camera as calibration files give it (OpenCV's frame: y down, ``f_y > 0``).

    ``rms_px``: the calibration's reprojection error where known (NaN otherwise); ``source``: what
    it was read from.
    """

    xi: float
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    skew_px: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    width_px: int = 0
    height_px: int = 0
    rms_px: float = float("nan")
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "calibration"
        for name in ("xi", "fx_px", "fy_px", "cx_px", "cy_px", "skew_px", "k1", "k2", "p1", "p2", "rms_px"):
            object.__setattr__(self, name, float(getattr(self, name)))  # plain floats (YAML, JSON)
            if name != "rms_px" and not math.isfinite(getattr(self, name)):
                raise CalibrationFileError(f"{where}: {name} is not a finite number")
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        if self.xi < 0:
            raise CalibrationFileError(f"{where}: xi = {self.xi:g} < 0 is not a unified-model camera")
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise CalibrationFileError(
                f"{where}: focal lengths must be > 0 (f_x = {self.fx_px:g}, f_y = {self.fy_px:g})")
        if self.width_px <= 0 or self.height_px <= 0:
            raise CalibrationFileError(f"{where}: no image size (image_width, image_height): give --width and --height")

    def camera(self, max_view_angle_deg: float = 180.0) -> CentralCamera:
        """The :class:`CentralCamera` (mirror frame = this frame with y reversed)."""
        return CentralCamera.from_generalized_focal(
            self.xi, self.fx_px, self.fy_px, self.cx_px, self.cy_px, self.width_px, self.height_px,
            max_view_angle_deg, skew_px=self.skew_px, k1=self.k1, k2=self.k2, p1=self.p1, p2=self.p2)

    def camera_block(self) -> dict:
        """The scenario ``camera`` block (:class:`catavs.scenario.CameraSpec` fields)."""
        return {
            "mirror": "unified", "xi": self.xi,
            "gamma_u_px": self.fx_px, "gamma_v_px": self.fy_px, "u0_px": self.cx_px, "v0_px": self.cy_px,
            "skew_px": self.skew_px, "k1": self.k1, "k2": self.k2, "p1": self.p1, "p2": self.p2,
            "width_px": self.width_px, "height_px": self.height_px,
        }

    def with_size(self, width_px: int | None, height_px: int | None) -> OmniCalibration:
        d = asdict(self)
        d["width_px"] = width_px or self.width_px
        d["height_px"] = height_px or self.height_px
        return OmniCalibration(**d)


# ------------------------------------------------------------------------------------ OpenCV
def _node_value(node, name: str, where: str) -> np.ndarray:
    if node.isMap() and not node.isNone():
        mat = node.mat()
        if mat is None:
            raise CalibrationFileError(f"{where}: {name} is not a matrix")
        return np.asarray(mat, dtype=float)
    if node.isReal() or node.isInt():
        return np.array([node.real()])
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=float)
    raise CalibrationFileError(f"{where}: {name} is neither a number nor a matrix")


def _first(fs, names: tuple[str, ...]):
    for n in names:
        node = fs.getNode(n)
        if not node.isNone():
            return n, node
    return None, None


def read_opencv(path: str | Path, width_px: int | None = None, height_px: int | None = None) -> OmniCalibration:
    """An OpenCV omnidir calibration (cv::FileStorage YAML or XML). ``width_px``/``height_px``
    give the image size where the file has none (they override the file's otherwise)."""
    where = str(path)
    _readable(path)
    try:
        fs = cv2.FileStorage(where, cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):  # OpenCV's parser: a malformed file
        raise CalibrationFileError(f"{where}: not a readable OpenCV FileStorage file (YAML or XML)") from None
    try:
        if not fs.isOpened():
            raise CalibrationFileError(f"{where}: not a readable OpenCV FileStorage file (YAML or XML)")
        kname, knode = _first(fs, ("camera_matrix", "K", "cameraMatrix"))
        dname, dnode = _first(fs, ("distortion_coefficients", "D", "distCoeffs"))
        _, xnode = _first(fs, ("xi",))
        missing = [n for n, v in (("camera_matrix", knode), ("distortion_coefficients", dnode), ("xi", xnode))
                   if v is None]
        if missing:
            raise CalibrationFileError(f"{where}: no {', '.join(missing)} (not an OpenCV omnidir calibration)")
        K = _node_value(knode, kname, where)
        D = _node_value(dnode, dname, where).reshape(-1)
        xi = _node_value(xnode, "xi", where).reshape(-1)
        if K.shape != (3, 3) or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise CalibrationFileError(f"{where}: {kname} must be 3x3 [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        if D.size != 4:
            raise CalibrationFileError(f"{where}: {dname} must hold 4 coefficients (k1, k2, p1, p2), got {D.size}")
        if xi.size != 1:
            raise CalibrationFileError(f"{where}: xi must be one number")
        size = {}
        for key in ("image_width", "image_height"):
            node = fs.getNode(key)
            size[key] = int(node.real()) if not node.isNone() and (node.isInt() or node.isReal()) else 0
        rms_node = fs.getNode("rms")
        rms = float(rms_node.real()) if not rms_node.isNone() and rms_node.isReal() else float("nan")
    finally:
        fs.release()
    return OmniCalibration(
        float(xi[0]), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), float(K[0, 1]),
        *map(float, D), width_px or size["image_width"], height_px or size["image_height"], rms, where)


def write_opencv(path: str | Path, cal: OmniCalibration) -> Path:
    """Write ``cal`` as OpenCV omnidir does (cv::FileStorage; YAML or XML by the suffix)."""
    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml", ".xml"):
        raise CalibrationFileError(f"{path}: an OpenCV calibration file ends in .yaml, .yml or .xml")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    except cv2.error:
        fs = None
    if fs is None or not fs.isOpened():
        raise CalibrationFileError(f"{path}: cannot write")
    try:
        fs.write("image_width", int(cal.width_px))
        fs.write("image_height", int(cal.height_px))
        fs.write("camera_matrix", np.array([[cal.fx_px, cal.skew_px, cal.cx_px], [0.0, cal.fy_px, cal.cy_px],
                                            [0.0, 0.0, 1.0]]))
        fs.write("distortion_coefficients", np.array([[cal.k1, cal.k2, cal.p1, cal.p2]]))
        fs.write("xi", np.array([[cal.xi]]))
        if math.isfinite(cal.rms_px):
            fs.write("rms", float(cal.rms_px))
    finally:
        fs.release()
    return path


# ------------------------------------------------------------------------------------ Kalibr
def _numbers(value, n: int, name: str, where: str) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise CalibrationFileError(f"{where}: {name} must be a list of {n} numbers")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{where}: {name} must be a list of {n} numbers") from None
    if isinstance(value[0], bool):
        raise CalibrationFileError(f"{where}: {name} must be a list of {n} numbers")
    return out


def read_kalibr(path: str | Path, camera: str | None = None) -> OmniCalibration:
    """A Kalibr camchain YAML (``camera_model: omni``, ``distortion_model: radtan`` or ``none``):
    the camera named ``camera`` (default: the first, cam0 in a chain)."""
    where = str(path)
    doc = _load_yaml(path)
    if not isinstance(doc, dict) or not doc:
        raise CalibrationFileError(f"{where}: not a Kalibr camchain (a mapping of cameras cam0, cam1, ...)")
    name = camera or ("cam0" if "cam0" in doc else next(iter(doc)))
    cam = doc.get(name)
    if not isinstance(cam, dict):
        raise CalibrationFileError(f"{where}: no camera {name!r} in the camchain (has {', '.join(map(str, doc))})")
    where = f"{where}: {name}"
    model = cam.get("camera_model")
    if model != "omni":
        raise CalibrationFileError(f"{where}: camera_model {model!r} is not supported (only 'omni', the unified model)")
    dist = cam.get("distortion_model", "none")
    if dist not in ("radtan", "none"):
        raise CalibrationFileError(f"{where}: distortion_model {dist!r} is not supported (only 'radtan' or 'none')")
    xi, fu, fv, pu, pv = _numbers(cam.get("intrinsics"), 5, "intrinsics [xi, fu, fv, pu, pv]", where)
    coeffs = [0.0] * 4
    if dist == "radtan":
        coeffs = _numbers(cam.get("distortion_coeffs"), 4, "distortion_coeffs [k1, k2, r1, r2]", where)
    elif cam.get("distortion_coeffs") not in (None, []) and any(cam["distortion_coeffs"]):
        raise CalibrationFileError(f"{where}: distortion_model none with non-zero distortion_coeffs")
    w, h = (int(v) for v in _numbers(cam.get("resolution"), 2, "resolution [width, height]", where))
    return OmniCalibration(xi, fu, fv, pu, pv, 0.0, *coeffs, w, h, source=where)


def write_kalibr(path: str | Path, cal: OmniCalibration, rostopic: str = "/cam0/image_raw") -> Path:
    """Write ``cal`` as a one-camera Kalibr camchain (Kalibr's omni model has no skew: refused)."""
    path = Path(path)
    if cal.skew_px != 0:
        raise CalibrationFileError(f"{path}: Kalibr's omni model has no skew (s = {cal.skew_px:g}); "
                                   "calibrate with the skew fixed at 0 to write a camchain")
    doc = {"cam0": {
        "camera_model": "omni",
        "intrinsics": [cal.xi, cal.fx_px, cal.fy_px, cal.cx_px, cal.cy_px],
        "distortion_model": "radtan",
        "distortion_coeffs": [cal.k1, cal.k2, cal.p1, cal.p2],
        "resolution": [int(cal.width_px), int(cal.height_px)],
        "rostopic": rostopic,
    }}
    try:
        path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    except OSError as err:
        raise CalibrationFileError(f"{path}: cannot write ({err.strerror})") from None
    return path


# ------------------------------------------------------------------------------------ either
def read_calibration(path: str | Path, width_px: int | None = None, height_px: int | None = None) -> OmniCalibration:
    """Read an OpenCV omnidir (YAML/XML) or Kalibr camchain file, told apart by their content."""
    text = _readable(path)
    head = text.lstrip()[:200]
    if head.startswith("<?xml") or head.startswith("<opencv_storage") or head.startswith("%YAML"):
        return read_opencv(path, width_px, height_px)
    doc = _load_yaml(path)
    if isinstance(doc, dict) and any(isinstance(v, dict) and "camera_model" in v for v in doc.values()):
        return read_kalibr(path).with_size(width_px, height_px)
    if isinstance(doc, dict) and any(k in doc for k in ("camera_matrix", "K", "cameraMatrix")):
        return read_opencv(path, width_px, height_px)
    raise CalibrationFileError(f"{path}: neither an OpenCV omnidir calibration (camera_matrix, "
                               "distortion_coefficients, xi) nor a Kalibr camchain (cam0: camera_model ...)")


def _readable(path: str | Path) -> str:
    p = Path(path)
    if not p.is_file():
        raise CalibrationFileError(f"{path}: no such file")
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CalibrationFileError(f"{path}: not a text file (not UTF-8)") from None
    except OSError as err:
        raise CalibrationFileError(f"{path}: cannot read ({err.strerror})") from None


def _load_yaml(path: str | Path):
    text = _readable(path)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        line = getattr(getattr(err, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise CalibrationFileError(f"{path}: not valid YAML{where}") from None
