"""The colouriser's stage: cloud, image and camera info matched by approximate time, coloured at the image's exposure."""

from __future__ import annotations

import bisect
import dataclasses
from collections import deque
from typing import Any, Callable

import numpy as np

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.colourise import Colouriser, ColouriserConfig
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.point_state import SeenPoints, point_ids
from weedseg_ros.core.stages.odometry import OdometryConfig, OdometryInput, OdometryWait
from weedseg_ros.core.stages.reports import DropCallback, WarningCallback, ignore_drop, ignore_warning
from weedseg_ros.core.sync import DROP_SUPERSEDED, ApproximateTimePolicy
from weedseg_ros.core.transforms import interpolate_transform, invert_transform, rotation_angle
from weedseg_ros.errors import ConfigError, InputRejected

__all__ = [
    "SyncConfig",
    "IMAGE_TRANSPORTS",
    "ImageInputConfig",
    "image_topic",
    "ColourisationWaitConfig",
    "ColouredFrame",
    "ColourisationStage",
]


@dataclasses.dataclass(frozen=True)
class SyncConfig:
    """Approximate-time matching of cloud, image and camera info (parameters ``sync.*``)."""

    queue_size: int = param(10, "messages kept per input while looking for the best set", min=1, max=1000, advanced=True)
    max_interval: float = param(0.2, "largest stamp spread of a matched set [s] (0: no limit)", min=0.0, max=60.0)
    age_penalty: float = param(0.1, "penalty per second of lateness of a later candidate set", min=0.0, max=100.0, advanced=True)
    lower_bounds: tuple[float, ...] = param(
        (0.04, 0.01, 0.01), "least time between two messages of the cloud, image, camera info inputs [s] (1 / the "
        "highest rate each can have: the defaults hold for lidars up to 25 Hz and cameras up to 100 Hz); with them a "
        "set is sent as soon as no later message can beat it, with 0 it waits for the next message of every input "
        "(one sensor period of latency)", min=0.0, max=60.0, advanced=True
    )

    def __post_init__(self) -> None:
        validate(self)
        if len(self.lower_bounds) != 3:
            raise ConfigError("SyncConfig.lower_bounds needs 3 values (cloud, image, camera info)")



IMAGE_TRANSPORTS = ("raw", "compressed")


@dataclasses.dataclass(frozen=True)
class ImageInputConfig:
    """How camera images arrive: raw sensor_msgs/Image, or CompressedImage (JPEG/PNG) on ``<image>/compressed``."""

    image_transport: str = param(
        "raw", "camera images as raw Image on the image topic, or 'compressed' (CompressedImage, JPEG or PNG) on "
        "<image topic>/compressed, as image_transport publishes and many bags record them",
        choices=IMAGE_TRANSPORTS)

    def __post_init__(self) -> None:
        validate(self)


def image_topic(base_topic: str, config: ImageInputConfig) -> str:
    """The topic the images come on: ``base_topic`` itself (raw) or image_transport's ``<base_topic>/compressed``."""
    return base_topic if config.image_transport == "raw" else f"{base_topic}/{config.image_transport}"


@dataclasses.dataclass(frozen=True)
class ColourisationWaitConfig:
    """How many matched sets may wait for odometry at their image's exposure, and the camera's and the ground
    correction's timing."""

    wait_queue_size: int = param(5, "matched sets whose image is newer than the odometry that may wait", min=0, max=100, advanced=True)
    ground_time_offset: float = param(
        0.05, "a scan's ground correction is taken to hold this long after the scan stamp [s]: a plane fit over a "
        "whole 3-D lidar sweep describes the middle of the sweep (half the sweep period, 0.05 for a 10 Hz VLP-16; "
        "about 0 for a line scan); the camera's correction is interpolated between the two nearest ones",
        min=0.0, max=1.0)
    camera_time_offset: float = param(
        0.0, "a camera image was exposed at its stamp plus this [s]: a driver that stamps a frame when it arrives "
        "is late by the camera's latency (e.g. -0.04 for a USB camera 40 ms late); the camera pose is taken at the "
        "exposure (weedseg_ros camera-offset estimates it from a recording)", min=-0.5, max=0.5)
    ground_history_size: int = param(
        20, "ground corrections kept to interpolate the one at an image stamp (the set waits for its next cloud, "
        "so the newest correction is usually of a scan after the image)", min=1, max=1000, advanced=True)

    def __post_init__(self) -> None:
        validate(self)



CLOUD, IMAGE, INFO = 0, 1, 2
#: A CameraInfo R further than this [deg] from identity is a rectification the raw projection would ignore.
_RECTIFICATION_TOLERANCE_DEG = 0.01
_INPUT_NAMES = ("cloud", "image", "camera info")


@dataclasses.dataclass(frozen=True)
class ColouredFrame:
    """A coloured cloud with the image it was coloured from (``image_item``: the caller's opaque image)."""

    stamp_ns: int
    cloud: np.ndarray
    rgb_image: np.ndarray
    image_item: Any
    image_stamp_ns: int
    T_cam_odom: np.ndarray  # the camera pose at the image's exposure (ColourisationStage.exposure_ns)
    camera: PinholeCamera | None = None  # the camera model of the matched camera info


class ColourisationStage:
    """Approximate-time matching of cloud, image and camera info, then colourisation at the image's exposure.

    The camera pose at the image's exposure ``t_img`` (its stamp + ``camera_time_offset``): ``T_cam_odom =
    inv(T_odom_base(t_img) @ T_base_cam)`` with
    ``T_odom_base(t_img) = T_odom_footprint(t_img) @ T_footprint_base(t_img)`` -- odometry (x, y, yaw)
    interpolated at the exposure, composed with the ground correction at the exposure -- and
    ``T_base_cam`` the calibration.  Ground corrections are kept by scan stamp; each is taken to hold at
    ``stamp + ground_time_offset`` (a sweep's plane fit describes the middle of the sweep) and the one at
    the exposure is interpolated between the two nearest (held beyond the newest / before the oldest).
    Not simply the newest: approximate-time matching completes a set only once the next cloud has arrived,
    so the newest correction is then of a scan that started after the image.  A matched set whose exposure
    is newer than the odometry waits (``wait_queue_size``) for it.

    With ``drop_invalid`` the coloured cloud keeps the points this image sees and, by ``point_id``, those an
    earlier image saw (:class:`~weedseg_ros.core.point_state.SeenPoints`), with this image's ``visible`` flag:
    what the camera has seen of the buffer, so the classified cloud keeps a point's label after it left the
    image.

    Items are opaque; ``decode_cloud(item) -> structured array`` and ``decode_image(item) -> (rgb, width,
    height)`` turn them into arrays when a set is used.  Camera infos are decoded on arrival
    (``decode_camera(item) -> PinholeCamera``) and images checked on arrival (``check_image(item)``, raising
    like ``decode_image``), so a bad one is refused before matching and cannot take a good cloud down with it.
    """

    def __init__(self, colouriser_config: ColouriserConfig, sync: SyncConfig, odometry: OdometryConfig,
                 wait: ColourisationWaitConfig, T_base_cam: np.ndarray, *,
                 decode_cloud: Callable[[Any], np.ndarray], decode_image: Callable[[Any], tuple[np.ndarray, int, int]],
                 decode_camera: Callable[[Any], PinholeCamera], check_image: Callable[[Any], None] | None = None,
                 on_drop: DropCallback = ignore_drop, on_warning: WarningCallback = ignore_warning,
                 on_unmatched: DropCallback = ignore_drop) -> None:
        self.colouriser = Colouriser(colouriser_config)
        self.seen = SeenPoints()
        self.sync = sync
        self.wait = wait
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.decode_cloud = decode_cloud
        self.decode_image = decode_image
        self.decode_camera = decode_camera
        self.check_image = check_image
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.on_unmatched = on_unmatched
        self.history = odometry.history()
        self.odometry = OdometryInput(self.history, on_drop, on_warning)
        self.grounds: deque[tuple[int, np.ndarray]] = deque(maxlen=max(int(wait.ground_history_size), 1))
        self.ground_clock = StreamClock("ground pose", repeats=True)
        self.policy = self._new_policy()
        self.clocks = [StreamClock(name, repeats=True) for name in _INPUT_NAMES]  # equal stamps: as the C++ policy
        #: matched ((cloud_ns, cloud), (image_ns, image), (info_ns, camera)) sets waiting for odometry at the exposure
        self.waiting = OdometryWait(wait.wait_queue_size, "cloud", on_drop,
                                    stamp_of=lambda matched: self.exposure_ns(matched[IMAGE][0]),
                                    label_of=lambda matched: matched[CLOUD][0],
                                    pose_context="no camera pose at the image's exposure: ", history=self.history)
        self.reported_rectification = False
        self.checked_camera: PinholeCamera | None = None  # the camera model checked last (a decoder may repeat it)

    def _new_policy(self) -> ApproximateTimePolicy:
        cfg = self.sync
        return ApproximateTimePolicy(
            3,
            cfg.queue_size,
            max_interval_ns=int(round(cfg.max_interval * 1e9)) if cfg.max_interval > 0 else None,
            age_penalty=cfg.age_penalty,
            lower_bounds_ns=[int(round(b * 1e9)) for b in cfg.lower_bounds],
            on_drop=self._on_sync_drop,
        )

    def _on_sync_drop(self, index: int, stamp_ns: int, item: Any, reason: str) -> None:
        # 'superseded' is the policy working as designed (inputs at different rates); the rest lose data.
        report = self.on_unmatched if reason == DROP_SUPERSEDED else self.on_drop
        report(f"sync_{reason}", f"{_INPUT_NAMES[index]} {stamp_ns} not matched ({reason})")

    def queue_lengths(self) -> dict[str, int]:
        """What the stage holds between messages, by name (diagnostics: none may grow without bound)."""
        queued = self.policy.stats["queued"]
        return {"sets_waiting": len(self.waiting), "odometry_samples": len(self.history), "grounds": len(self.grounds),
                **{f"sync_{name.replace(' ', '_')}": int(n) for name, n in zip(_INPUT_NAMES, queued)},
                "seen_points": len(self.seen)}

    # -- inputs ---------------------------------------------------------------------------------------------
    def add_odometry(self, stamp_ns: int, T_odom_base: np.ndarray) -> list[ColouredFrame]:
        result = self.odometry.add(stamp_ns, T_odom_base)
        if result.clock_jumped_back or result.clock_jumped_ahead:
            self.on_warning("clock_jump", "odometry clock jumped: waiting sets of the old timeline discarded")
            self.waiting.keep_timeline(stamp_ns)
        return self._colourise_waiting()

    @property
    def T_footprint_base(self) -> np.ndarray | None:
        """The newest ground correction (None before the first)."""
        return self.grounds[-1][1] if self.grounds else None

    def add_ground(self, stamp_ns: int, T_footprint_base: np.ndarray) -> None:
        """A scan's pose correction (base_footprint -> base_link) from the pose corrector, by scan stamp.

        Corrections arrive in stamp order (:class:`~weedseg_ros.core.clock.StreamClock`): a clock jump either way
        restarts the history, an older stamp is refused (``out_of_order``), an equal one replaces the correction.
        """
        T = np.asarray(T_footprint_base, dtype=np.float64)
        if self.ground_clock.admit(stamp_ns) is not None:
            self.grounds.clear()
        elif self.grounds and stamp_ns == self.grounds[-1][0]:
            self.grounds.pop()
        self.ground_clock.observe(stamp_ns)
        self.grounds.append((int(stamp_ns), T))

    def ground_at(self, stamp_ns: int) -> np.ndarray:
        """``T_footprint_base`` at ``stamp_ns``: interpolated between the corrections around it (see the class)."""
        if not self.grounds:
            raise InputRejected("no_ground_pose", "no ground pose yet: the camera height is unknown")
        offset = int(round(self.wait.ground_time_offset * 1e9))
        query = int(stamp_ns) - offset  # compare with the scan stamps
        stamps = [s for s, _ in self.grounds]
        after = bisect.bisect_right(stamps, query)
        if after == 0:
            return self.grounds[0][1]
        if after == len(stamps):
            return self.grounds[-1][1]
        (s0, T0), (s1, T1) = self.grounds[after - 1], self.grounds[after]
        return interpolate_transform(T0, T1, (query - s0) / (s1 - s0))

    def add_cloud(self, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        return self._add(CLOUD, stamp_ns, item)

    def add_image(self, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        if self.check_image is not None:
            self.check_image(item)
        return self._add(IMAGE, stamp_ns, item)

    def add_camera_info(self, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        camera = self.decode_camera(item)
        self._check_rectification(camera)
        return self._add(INFO, stamp_ns, camera)

    def _check_rectification(self, camera: PinholeCamera) -> None:
        """A camera with a rectification R (stereo, KITTI) while ``rectified`` is false: said once
        (``camera_rectification_ignored``): the raw projection uses K and D only, so an extrinsic of the rectified
        camera (KITTI's) or rectified images land the points off by R."""
        if self.colouriser.config.rectified or self.reported_rectification or camera is self.checked_camera:
            return
        self.checked_camera = camera
        angle = float(np.degrees(rotation_angle(camera.R)))
        if angle > _RECTIFICATION_TOLERANCE_DEG:
            self.reported_rectification = True
            self.on_warning("camera_rectification_ignored",
                            f"camera info has a rectification R {angle:.2f} deg from identity, but the colouriser's "
                            "parameter rectified is false: points are projected into the raw image with K and D and R "
                            "is not used; if the images are rectified (image_rect) or camera_to_base is the rectified "
                            "camera's pose (KITTI), set rectified: true; reported once")

    def _add(self, index: int, stamp_ns: int, item: Any) -> list[ColouredFrame]:
        jump = self.clocks[index].admit(stamp_ns)
        if jump is not None:
            self.on_warning("clock_jump", f"{_INPUT_NAMES[index]} clock jumped {jump}: synchroniser reset")
            self.policy.reset()
            for clock in self.clocks:  # the new timeline starts here (an old maximum would make every later stamp a jump)
                clock.reset()
            self.history.keep_timeline(stamp_ns)  # the old timeline's odometry must not give a pose of the new one
            self.seen.reset()  # the integrator restarted: its point ids start again
            self.waiting.keep_timeline(stamp_ns)
        self.clocks[index].observe(stamp_ns)
        for matched in self.policy.add(index, stamp_ns, (stamp_ns, item)):
            self.waiting.push(matched)
        return self._colourise_waiting()

    # -- processing -------------------------------------------------------------------------------------------
    def _colourise_waiting(self) -> list[ColouredFrame]:
        """Colour matched sets in order until one must wait for odometry at its image's exposure."""
        return self.waiting.process(lambda matched: self._colourise(*matched))

    def exposure_ns(self, image_ns: int) -> int:
        """When the image stamped ``image_ns`` was exposed: its stamp + ``camera_time_offset``."""
        return int(image_ns) + int(round(self.wait.camera_time_offset * 1e9))

    def camera_pose(self, exposure_ns: int) -> np.ndarray:
        """``T_cam_odom`` at ``exposure_ns``; :class:`PoseUnavailableError` / :class:`InputRejected` if unknown."""
        T_footprint_base = self.ground_at(exposure_ns)
        T_odom_base = self.history.at(exposure_ns) @ T_footprint_base
        return invert_transform(T_odom_base @ self.T_base_cam)

    def _colourise(self, cloud_in: tuple[int, Any], image_in: tuple[int, Any], info_in: tuple[int, Any]) -> ColouredFrame:
        (cloud_ns, cloud_item), (image_ns, image_item), (_, camera) = cloud_in, image_in, info_in
        T_cam_odom = self.camera_pose(self.exposure_ns(image_ns))
        rgb, width, height = self.decode_image(image_item)
        if camera.image_size != (width, height):
            raise InputRejected(
                "camera_info_size_mismatch",
                f"camera info describes a {camera.image_size[0]}x{camera.image_size[1]} image, the image is {width}x{height}",
            )
        cloud = self.decode_cloud(cloud_item)
        ids = point_ids(cloud) if self.colouriser.config.drop_invalid else None
        select = None if ids is None else (lambda visible: self.seen.update(ids, visible))
        coloured = self.colouriser.colourise(cloud, rgb, camera, T_cam_odom, select=select)
        return ColouredFrame(cloud_ns, coloured, rgb, image_item, image_ns, T_cam_odom, camera)
