"""Exceptions raised at the boundaries of the core.

Each names the offending value in its message. ``assert`` is kept for internal invariants.
"""


class InsMapperError(Exception):
    """Base class of every error the core raises on purpose."""


class ConfigError(InsMapperError, ValueError):
    """A configuration value, file or preset is invalid."""


class CalibrationError(InsMapperError, ValueError):
    """Camera intrinsics or extrinsics are missing, non-finite or inconsistent."""


class CheckpointError(InsMapperError):
    """A checkpoint file is missing, truncated, foreign or does not match the model."""


class InputError(InsMapperError, ValueError):
    """Inference input (images, camera count, shapes) does not match what the model expects."""


class DataError(InsMapperError):
    """A dataset, world, map or bag on disk is missing, malformed or inconsistent."""
