"""sensor_msgs/CameraInfo <-> :class:`~weedseg_ros.core.camera.PinholeCamera`.

All validation lives in ``PinholeCamera`` (K zero/non-finite, unknown model, D length, sizes, ROI...);
this module only moves numbers between the message and the model, so a bad message raises the same
:class:`~weedseg_ros.errors.CameraInfoError` whether it comes from rclpy or a rosbags (duck-typed) message.
ROS 1 style upper-case ``D``/``K``/``R``/``P`` attributes are accepted as well.
"""

from __future__ import annotations

import array
import numbers
from typing import Any

import numpy as np
from sensor_msgs.msg import CameraInfo

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.errors import CameraInfoError
from weedseg_ros.msgs.time import make_header

__all__ = ["camera_info_to_model", "CameraInfoDecoder", "model_to_camera_info"]


def _field(msg: Any, name: str) -> Any:
    for candidate in (name, name.upper()):
        if hasattr(msg, candidate):
            return getattr(msg, candidate)
    raise CameraInfoError(f"{type(msg).__name__} has no field {name!r}; not a CameraInfo")


def _numbers(value: Any, name: str) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise CameraInfoError(f"CameraInfo {name} must be numbers, got {type(value).__name__}")
    try:
        return np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise CameraInfoError(f"CameraInfo {name} must be numbers: {err}") from err


def _integer(value: Any, name: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise CameraInfoError(f"CameraInfo {name}={value!r} is not an integer")
    return int(value)


def camera_info_to_model(msg: Any) -> PinholeCamera:
    """The camera model of a CameraInfo message (rclpy or duck-typed); :class:`CameraInfoError` if unusable."""
    K = _numbers(_field(msg, "k"), "K")
    R = _numbers(_field(msg, "r"), "R")
    P = _numbers(_field(msg, "p"), "P")
    D = _numbers(_field(msg, "d"), "D")
    for name, values, size in (("K", K, 9), ("R", R, 9), ("P", P, 12)):
        if values.size != size:
            raise CameraInfoError(f"CameraInfo {name} has {values.size} values, expected {size}")
    model = _field(msg, "distortion_model")
    if not isinstance(model, str):
        raise CameraInfoError(f"distortion_model must be a string, got {type(model).__name__}")
    roi_msg = _field(msg, "roi")
    try:
        roi = (
            _integer(roi_msg.x_offset, "roi.x_offset"),
            _integer(roi_msg.y_offset, "roi.y_offset"),
            _integer(roi_msg.width, "roi.width"),
            _integer(roi_msg.height, "roi.height"),
            bool(roi_msg.do_rectify),
        )
    except AttributeError as err:
        raise CameraInfoError(f"CameraInfo roi is incomplete: {err}") from err
    return PinholeCamera(
        width=_integer(_field(msg, "width"), "width"),
        height=_integer(_field(msg, "height"), "height"),
        K=K.reshape(3, 3),
        D=tuple(D.tolist()),
        distortion_model=model,
        R=R.reshape(3, 3),
        P=P.reshape(3, 4),
        binning_x=_integer(_field(msg, "binning_x"), "binning_x"),
        binning_y=_integer(_field(msg, "binning_y"), "binning_y"),
        roi=roi,
    )


class CameraInfoDecoder:
    """:func:`camera_info_to_model` for a stream: a message that describes the same camera as the previous one
    (every field but the header equal) gives the previous model, which is immutable, without building and
    validating it again.  Errors are those of :func:`camera_info_to_model`; a refused message is not kept."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._model: PinholeCamera | None = None

    @staticmethod
    def _key_of(msg: Any) -> tuple | None:
        try:
            roi = _field(msg, "roi")
            return (tuple(_numbers(_field(msg, name), name).tolist() for name in ("k", "r", "p", "d")),
                    _field(msg, "distortion_model"), _field(msg, "width"), _field(msg, "height"),
                    _field(msg, "binning_x"), _field(msg, "binning_y"),
                    (roi.x_offset, roi.y_offset, roi.width, roi.height, roi.do_rectify))
        except (CameraInfoError, AttributeError):
            return None  # decoded (and refused) in full below

    def __call__(self, msg: Any) -> PinholeCamera:
        key = self._key_of(msg)
        if key is not None and key == self._key and self._model is not None:
            return self._model
        model = camera_info_to_model(msg)
        self._key, self._model = key, model
        return model


def model_to_camera_info(cam: PinholeCamera, frame_id: str, stamp_ns: int) -> CameraInfo:
    """A CameraInfo message describing ``cam`` (full-resolution K/P with its binning and ROI, as on the wire)."""
    if not isinstance(cam, PinholeCamera):
        raise CameraInfoError(f"expected a PinholeCamera, got {type(cam).__name__}")
    msg = CameraInfo()
    msg.header = make_header(frame_id, stamp_ns, CameraInfoError, "the camera info")
    msg.width, msg.height = cam.width, cam.height
    msg.distortion_model = cam.distortion_model
    msg.d = array.array("d", cam.D)
    msg.k = cam.K.reshape(-1).astype(np.float64)
    msg.r = cam.R.reshape(-1).astype(np.float64)
    msg.p = cam.P.reshape(-1).astype(np.float64)
    msg.binning_x, msg.binning_y = cam.binning_x, cam.binning_y
    x_offset, y_offset, width, height, do_rectify = cam.roi
    msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = x_offset, y_offset, width, height
    msg.roi.do_rectify = do_rectify
    return msg
