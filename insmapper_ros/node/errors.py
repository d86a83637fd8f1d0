"""Errors of the node shell."""

from insmapper_ros.errors import InsMapperError


class NodeStartError(InsMapperError):
    """The node cannot start (bad parameters, calibration file or model); the message says why."""


class NodeUnavailableError(InsMapperError):
    """A tool's peer node is absent, exited or went away (e.g. a lockstep replay's mapper)."""
