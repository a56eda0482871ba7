"""User-facing errors.

Everything a user can cause (a bad file, a cloud in millimetres, an unknown gripper name) raises a
subclass of :class:`ShapegraspError`. The command line turns these into one line on stderr and exit
code 2. Programming errors stay ordinary exceptions with tracebacks.
"""

from __future__ import annotations


class ShapegraspError(Exception):
    """Base class of every error a user can cause."""

    exit_code = 2


class InputFileError(ShapegraspError):
    """A file is missing, unreadable or malformed."""


class CloudError(ShapegraspError):
    """A point cloud is unusable: empty, too small, non-finite, or in the wrong units."""


class GripperError(ShapegraspError):
    """An unknown gripper name or a bad gripper description."""


class ConfigError(ShapegraspError):
    """A configuration value is out of range or of the wrong type."""


class ObjectError(ShapegraspError):
    """An unknown object name, or an object mesh that cannot be used."""


class CheckpointError(ShapegraspError):
    """A model checkpoint is corrupt or does not match the model it is loaded into."""


class DeviceError(ShapegraspError):
    """A requested compute device is not available."""
