"""Calibration of real cameras: calibration files (OpenCV omnidir, Kalibr camchain) and checkerboard
calibration with ``cv2.omnidir`` (:mod:`catavs.calibration.files`, :mod:`catavs.calibration.calibrate`).

The package re-exports the public names of :mod:`catavs.calibration.files` (``X as X``: an
explicit re-export; its ``__all__`` is the one list of them)."""

from catavs.calibration.files import CalibrationFileError as CalibrationFileError
from catavs.calibration.files import OmniCalibration as OmniCalibration
from catavs.calibration.files import read_calibration as read_calibration
from catavs.calibration.files import read_kalibr as read_kalibr
from catavs.calibration.files import read_opencv as read_opencv
from catavs.calibration.files import write_kalibr as write_kalibr
from catavs.calibration.files import write_opencv as write_opencv
