"""How a stage reports: the callback types, their silent defaults and the error-to-counter table."""

from __future__ import annotations

from typing import Callable

from weedseg_ros.core.odometry import REASON_EMPTY, REASON_GAP, REASON_NEWER, REASON_OLDER
from weedseg_ros.errors import InputRejected, PoseUnavailableError

__all__ = ["DropCallback", "WarningCallback", "ignore_drop", "ignore_warning", "pose_reason", "drop_reason"]

DropCallback = Callable[[str, str], None]
WarningCallback = Callable[[str, str], None]


def ignore_drop(reason: str, detail: str) -> None:
    """Default ``on_drop``: nothing (callers that care pass their own)."""


def ignore_warning(reason: str, text: str) -> None:
    """Default ``on_warning``."""


_POSE_REASONS = {
    REASON_EMPTY: "no_odometry",
    REASON_OLDER: "pose_older_than_history",
    REASON_GAP: "pose_gap",
    REASON_NEWER: "pose_newer_than_history",
}


def pose_reason(err: PoseUnavailableError) -> str:
    return _POSE_REASONS.get(getattr(err, "reason", ""), "pose_unavailable")


def _can_wait(err: PoseUnavailableError) -> bool:
    """Odometry may still arrive for this stamp (newer than the history, or no odometry yet)."""
    return bool(getattr(err, "retry_later", False)) or getattr(err, "reason", "") == REASON_EMPTY


def drop_reason(error: BaseException) -> str:
    """The diagnostics counter name for a refused input (the most specific error class wins)."""
    from weedseg_ros import errors

    if isinstance(error, InputRejected):
        return error.reason
    if isinstance(error, PoseUnavailableError):
        return pose_reason(error)
    for cls, reason in (
        (errors.StampError, "bad_stamp"),
        (errors.PointCloudFormatError, "malformed_cloud"),
        (errors.ImageFormatError, "malformed_image"),
        (errors.CameraInfoError, "bad_camera_info"),
        (errors.LaserScanFormatError, "malformed_scan"),
        (errors.TransformError, "bad_transform"),
        (errors.MessageFormatError, "malformed_message"),
        (errors.EstimationError, "estimation_failed"),
        (errors.ModelFileError, "model_mismatch"),
        (errors.ConfigError, "bad_config"),
    ):
        if isinstance(error, cls):
            return reason
    return "rejected"
