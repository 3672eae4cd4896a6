"""rbot_calibration: hand-eye (AX = XB) and robot-world-hand-eye (AX = YB) calibration.

The core (``closed_form``, ``refine``, ``calibrate``, ``samples``) imports numpy, scipy and rbot_kinematics only.
"""
from .calibrate import METHODS, SETUPS, BadSample, CalibrationError, CalibrationResult, calibrate

__all__ = ["calibrate", "CalibrationResult", "BadSample", "CalibrationError", "METHODS", "SETUPS"]
