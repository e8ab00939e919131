"""One exception hierarchy for the whole package.

Every error the package raises on bad input derives from :class:`WeedsegError`, so a node can catch
exactly the errors that mean "this message/file/parameter is bad" and keep running, while programming
errors (``TypeError`` from a bug, ``MemoryError``) still surface.  Each leaf class also derives from the
matching builtin (``ValueError``, ``OSError``) so generic callers keep working.
"""

from __future__ import annotations


class WeedsegError(Exception):
    """Base class of every error raised by weedseg_ros on bad input or state."""


class ConfigError(WeedsegError, ValueError):
    """A parameter or configuration value is missing, of the wrong type, or out of range."""


class MessageFormatError(WeedsegError, ValueError):
    """A ROS message cannot be interpreted (wrong sizes, unknown encoding, missing fields...)."""


class PointCloudFormatError(MessageFormatError):
    """A PointCloud2 message (or a structured array meant to become one) is malformed."""


class ImageFormatError(MessageFormatError):
    """An Image message is malformed or has an unsupported encoding."""


class CameraInfoError(MessageFormatError):
    """A CameraInfo message is unusable (zero K, unknown distortion model, size mismatch...)."""


class LaserScanFormatError(MessageFormatError):
    """A LaserScan message is malformed (angle increment zero, ranges/intensities size mismatch...)."""


class TransformError(MessageFormatError):
    """A pose, quaternion or transform is not finite or not a rigid transform."""


class StampError(WeedsegError, ValueError):
    """A message stamp is zero, out of order, or outside the data we can place it in."""


class PoseUnavailableError(StampError):
    """No odometry pose can be given for a stamp (before/after the buffered history, or a gap)."""


class EstimationError(WeedsegError, RuntimeError):
    """A robust estimate failed (too few inliers, implausible result) and must not be used."""


class ModelFileError(WeedsegError, ValueError):
    """A model file is corrupt, truncated, of an unknown version, or does not match the configuration."""


class MissingDependencyError(WeedsegError, ImportError):
    """An optional package that a tool needs (e.g. rosbags for the bag tools) is not installed."""


class BagError(WeedsegError, OSError):
    """A recording is missing, corrupt, or holds a topic/type that cannot be handled."""


class TrainingDataError(WeedsegError, ValueError):
    """Training / evaluation data is unusable: inconsistent shapes, no labelled rows, a single class."""


class InputRejected(WeedsegError):
    """A stage or node check refused an input; ``reason`` names the diagnostics counter it increments."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
