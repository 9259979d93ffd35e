"""Exceptions raised by the perception package."""


class PerceptionError(Exception):
    """Base of every error raised by ``perception``."""


class MapError(PerceptionError, ValueError):
    """An occupancy map or distance field was given bad input."""


class CalibrationError(PerceptionError, ValueError):
    """A stereo calibration is missing, malformed or inconsistent."""


class FrameError(PerceptionError, ValueError):
    """An image frame has the wrong size or type, or arrives out of order."""
