"""Exceptions raised by the MAVLink side of ``hardware``.

They are raised while connecting and starting (a message a user can act on); once the onboard loop
runs, link faults are failsafe events, never exceptions.
"""


class MavlinkError(Exception):
    """Base of every error raised by :mod:`hardware.mavlink`."""


class ProtocolError(MavlinkError):
    """pymavlink is not speaking MAVLink 2 (``MAVLINK20=1`` was not set before it was imported)."""


class SigningError(MavlinkError, ValueError):
    """A signing key file is missing or malformed."""


class ConnectError(MavlinkError):
    """No autopilot heartbeat, or the autopilot is not the one named on the command line."""


class ModeError(MavlinkError):
    """The autopilot is not armed or not in the mode the onboard runner needs."""


class ParamError(MavlinkError, ValueError):
    """A runner, failsafe or simulated-autopilot parameter is out of range."""
