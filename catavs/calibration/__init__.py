"""Calibration of real cameras: calibration files (OpenCV omnidir, Kalibr camchain) and checkerboard
calibration with ``cv2.omnidir`` (:mod:`catavs.calibration.files`, :mod:`catavs.calibration.calibrate`)."""

from catavs.calibration.files import (
    CalibrationFileError,
    OmniCalibration,
    read_calibration,
    read_kalibr,
    read_opencv,
    write_kalibr,
    write_opencv,
)

__all__ = [
    "CalibrationFileError",
    "OmniCalibration",
    "read_calibration",
    "read_kalibr",
    "read_opencv",
    "write_kalibr",
    "write_opencv",
]
