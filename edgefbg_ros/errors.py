"""The package's errors: one base class, one subclass per kind of bad input (docs/design.md §8).

Every error the package raises *on purpose* — a file that breaks its contract, a parameter
out of range, a device that went away — is an :class:`EdgefbgError`; its message is one line
that names the file, field or device and the problem. ``edgefbg`` (``cli.main``) prints that
line and exits 2; anything else that escapes a verb is a bug and is reported as one (an
"internal error" line, the traceback, exit 1). The nodes treat these errors as a refused
start (exit 2) or a refused message (counted, logged, the node keeps serving).

The input errors also subclass :class:`ValueError` (and the device error
:class:`RuntimeError`), the classes they were before this module existed, so code that
catches those keeps working. This module imports nothing of the package: every module may
raise these.
"""

from __future__ import annotations


class EdgefbgError(Exception):
    """Base of every error the package raises on purpose; the message is shown to the user."""


class ConfigError(EdgefbgError, ValueError):
    """A configuration value (a YAML key, a command-line option, a preset) is invalid."""


class ParameterError(ConfigError):
    """A parameter has the wrong type or lies outside its range; the message names it."""


class FileContentError(EdgefbgError, ValueError):
    """A file's content breaks its contract (docs/design.md §4–§6); the message names it."""


class DatasetError(FileContentError):
    """A data set violates the contract of docs/design.md §5; the message names the violation."""


class BagError(FileContentError):
    """A bag cannot be written or read; the message names the path and the reason."""


class QosError(FileContentError):
    """``offered_qos_profiles`` text that rosbag2 could not have written."""


class RepairError(FileContentError):
    """The directory holds nothing that can be recovered."""


class MessageError(FileContentError):
    """Serialised bytes are not a valid message of the expected type or layout."""


class ModelContractError(FileContentError):
    """The ONNX file does not follow docs/design.md §4, or does not match the data it is given."""


class RunFileError(FileContentError):
    """A file of a run directory cannot be used: truncated, corrupt, or of another run.

    Its own class so that a tuning worker fails just the trial whose directory is damaged and
    goes on with the next, while a :class:`ConfigError` (bad configuration) still stops it.
    """


class DeviceError(EdgefbgError, RuntimeError):
    """The device is gone or failed; the acquisition loop reconnects with back-off."""
