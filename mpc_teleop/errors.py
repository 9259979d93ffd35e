"""Exceptions raised by the controller package.

Construction and loading raise these with a message a user can act on. The control step itself never
raises: failures inside it are reported as data in its diagnostics.
"""


class MpcTeleopError(Exception):
    """Base of every error raised by ``mpc_teleop``."""


class ConfigError(MpcTeleopError, ValueError):
    """A parameter is missing, of the wrong type or out of its allowed range.

    Attributes:
        field: the parameter at fault as ``section.name`` (``None`` when not one field), so that a
            loader can point at its line.
    """

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class TrajectoryError(MpcTeleopError, ValueError):
    """A reference trajectory is malformed or violates the limits it was declared with."""


class SolverError(MpcTeleopError, ValueError):
    """A QP solver was asked for that is unknown or not installed."""
