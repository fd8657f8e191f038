"""The ``fidnet.Error`` hierarchy.

Every error fidnet raises is a :class:`fidnet.Error`; its message is exactly what the ``fidnet`` CLI
prints after ``error:`` for the same problem. Each class also derives from the built-in exception a
Python user would expect (``OSError`` for files, ``ValueError`` for bad input, ``RuntimeError`` for
the GPU), so ``except OSError`` and friends keep working.
"""


class Error(Exception):
    """Base class of every fidnet error."""


class FileError(Error, OSError):
    """A file could not be opened, read or written (missing, permissions, disk full)."""


class FormatError(Error, ValueError):
    """A file (or array) was read but is not what its format requires: bad size, header, ring value,
    or an unknown extension."""


class ScanError(Error, ValueError):
    """A scan has no point that can be used: empty, or every point invalid (NaN, at the origin)."""


class WeightsError(Error, ValueError):
    """A weight file lacks a tensor, has an unexpected one, or one of a wrong shape or dtype."""


class SettingError(Error, ValueError):
    """A setting is not valid: unknown sensor, device, precision, post-processing or format, an image
    size or field of view out of range, or a flag combination fidnet refuses."""


class ShapeError(Error, ValueError):
    """An array has a shape or dtype the operation cannot take (e.g. points that are not (N, 3|4|5))."""


class LimitError(Error, ValueError):
    """A resource limit of fidnet's own (file size, model width, flag range) was exceeded."""


class NonFiniteError(Error, ValueError):
    """The network's output has non-finite values for a scan (the message names the first stage); no
    labels are returned or written."""


class OutputError(Error, ValueError):
    """A run's outputs were refused before any work: an output would replace an input (a scan, its
    ground truth, the weights), or two scans would write the same file."""


class GpuError(Error, RuntimeError):
    """A GPU operation failed (device lost, validation error, out of memory)."""


class GpuUnavailableError(GpuError):
    """``device="gpu"`` was asked for but no adapter was found, or it lacks a feature fidnet needs."""


class InternalError(Error, RuntimeError):
    """An internal invariant of fidnet failed: a bug, never the user's input; please report it."""


__all__ = [
    "Error",
    "FileError",
    "FormatError",
    "ScanError",
    "WeightsError",
    "SettingError",
    "ShapeError",
    "LimitError",
    "NonFiniteError",
    "OutputError",
    "GpuError",
    "GpuUnavailableError",
    "InternalError",
]
