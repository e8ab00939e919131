"""PinholeCamera against OpenCV's projectPoints / fisheye.projectPoints / undistortPoints."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.transforms import rotation_from_rpy
from weedseg_ros.errors import CameraInfoError, PointCloudFormatError

WIDTH, HEIGHT = 1280, 1024
FX, FY, CX, CY = 900.0, 905.0, 640.5, 511.2
MODELS = {
    "plumb_bob": (-0.28, 0.07, 0.001, -0.0005, 0.01),
    "rational_polynomial": (0.5, -0.2, 0.001, 0.002, 0.01, 0.8, -0.1, 0.05),
    "equidistant": (0.05, -0.01, 0.002, -0.0003),
}


def _points(n: int = 20000, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-2.0, -2.0, 0.5], [2.0, 2.0, 5.0], (n, 3))


def _opencv_project(cam: PinholeCamera, points: np.ndarray) -> np.ndarray:
    D = np.asarray(cam.D, dtype=np.float64)
    if cam.distortion_model == "equidistant":
        out, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, D)
    else:
        out, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), cam.K, D)
    return out.reshape(-1, 2)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_raw_projection_matches_opencv(model: str) -> None:
    cam = PinholeCamera.from_intrinsics(WIDTH, HEIGHT, FX, FY, CX, CY, MODELS[model], model)
    points = _points()
    uv, valid = cam.project(points)
    reference = _opencv_project(cam, points)
    projectable = np.isfinite(uv[:, 0])
    assert projectable.sum() > 10000
    np.testing.assert_allclose(uv[projectable], reference[projectable], atol=1e-6)
    inside = ((reference[:, 0] >= -0.5) & (reference[:, 0] < WIDTH - 0.5)
              & (reference[:, 1] >= -0.5) & (reference[:, 1] < HEIGHT - 0.5))
    np.testing.assert_array_equal(valid, inside & projectable)
    assert 0 < valid.sum() < len(points)


def test_no_distortion_is_plain_pinhole() -> None:
    cam = PinholeCamera.from_intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
    uv, valid = cam.project(np.array([[0.0, 0.0, 2.0], [1.0, -0.5, 2.0], [0.0, 0.0, -1.0], [np.nan, 0, 1], [0, 0, 0]]))
    np.testing.assert_allclose(uv[:2], [[320.0, 240.0], [570.0, 115.0]])
    assert valid.tolist() == [True, True, False, False, False]
    assert np.isnan(uv[2:]).all()
    assert cam.image_size == (640, 480)


def test_image_borders_are_half_open() -> None:
    """Pixel centres are at integers: the image covers u in [-0.5, width - 0.5), v in [-0.5, height - 0.5)."""
    cam = PinholeCamera.from_intrinsics(100, 50, 100.0, 100.0, 0.0, 0.0)
    # u = 100 * x / z at -0.5, -0.4 (inside pixel 0), 99.49, 99.5 (past the last pixel), -0.51; v = 49.6 (outside).
    points = np.array([[-0.005, 0.0, 1.0], [-0.004, 0.0, 1.0], [0.9949, 0.0, 1.0], [0.995, 0.0, 1.0],
                       [-0.0051, 0.0, 1.0], [0.0, 0.496, 1.0]])
    assert cam.project(points)[1].tolist() == [True, True, True, False, False, False]


def test_fold_back_points_are_rejected() -> None:
    # r_d = r (1 - 0.4 r^2) peaks at r = 1/sqrt(1.2); a point at r = 2 maps to r_d = -1.2, i.e. back into view.
    cam = PinholeCamera.from_intrinsics(1000, 1000, 300.0, 300.0, 500.0, 500.0, (-0.4, 0.0, 0.0, 0.0, 0.0))
    assert cam.max_normalised_radius == pytest.approx(1 / np.sqrt(1.2), rel=1e-3)
    assert cam.max_normalised_radius <= 1 / np.sqrt(1.2)
    far_off_axis = np.array([[2.0, 0.0, 1.0]])
    opencv_uv = _opencv_project(cam, far_off_axis)[0]
    assert 0 <= opencv_uv[0] < 1000  # OpenCV happily puts it inside the image...
    uv, valid = cam.project(far_off_axis)
    assert not valid[0] and np.isnan(uv[0]).all()  # ...the model does not
    assert cam.project(np.array([[0.5, 0.0, 1.0]]))[1][0]


def test_rational_denominator_limits_radius() -> None:
    # denominator 1 - 0.5 r^2 vanishes at r = sqrt(2): the fold radius must stay below it.
    cam = PinholeCamera.from_intrinsics(640, 480, 300, 300, 320, 240, (0, 0, 0, 0, 0, -0.5, 0, 0), "rational_polynomial")
    assert 0 < cam.max_normalised_radius < np.sqrt(2)


def test_rectified_projection_uses_R_and_P() -> None:
    K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])
    R = rotation_from_rpy(0.01, -0.02, 0.015)
    P = np.array([[880.0, 0, 630.0, -88.0], [0, 880.0, 505.0, 0], [0, 0, 1.0, 0]])
    cam = PinholeCamera(WIDTH, HEIGHT, K, MODELS["plumb_bob"], "plumb_bob", R, P)
    points = _points(5000, 1)
    uv, valid = cam.project(points, rectified=True)
    rotated = points @ R.T
    expected_u = (880.0 * rotated[:, 0] + 630.0 * rotated[:, 2] - 88.0) / rotated[:, 2]
    expected_v = (880.0 * rotated[:, 1] + 505.0 * rotated[:, 2]) / rotated[:, 2]
    np.testing.assert_allclose(uv, np.stack([expected_u, expected_v], 1), atol=1e-9)
    # OpenCV: rectified pixel = P[:, :3] applied to R X, no distortion (baseline term zero here).
    cam0 = PinholeCamera(WIDTH, HEIGHT, K, MODELS["plumb_bob"], "plumb_bob", R, np.hstack([P[:, :3], np.zeros((3, 1))]))
    ref, _ = cv2.projectPoints(points, cv2.Rodrigues(R)[0], np.zeros(3), P[:, :3], None)
    np.testing.assert_allclose(cam0.project(points, rectified=True)[0], ref.reshape(-1, 2), atol=1e-6)
    assert valid.any() and not valid.all()


@pytest.mark.parametrize("rectified", [False, True])
def test_binning_and_roi_follow_image_geometry(rectified: bool) -> None:
    D = MODELS["plumb_bob"]
    full = PinholeCamera.from_intrinsics(WIDTH, HEIGHT, FX, FY, CX, CY, D)
    K = full.K
    binned = PinholeCamera(WIDTH, HEIGHT, K, D, "plumb_bob", None, full.P, binning_x=2, binning_y=4)
    roi = PinholeCamera(WIDTH, HEIGHT, K, D, "plumb_bob", None, full.P, roi=(100, 40, 640, 480, True))
    both = PinholeCamera(WIDTH, HEIGHT, K, D, "plumb_bob", None, full.P, 2, 2, (100, 40, 640, 480, False))
    assert binned.image_size == (640, 256) and roi.image_size == (640, 480) and both.image_size == (320, 240)
    points = _points(5000, 2)
    uv_full, _ = full.project(points, rectified=rectified)
    uv_bin, valid_bin = binned.project(points, rectified=rectified)
    np.testing.assert_allclose(uv_bin, uv_full / [2.0, 4.0], atol=1e-9)
    uv_roi, valid_roi = roi.project(points, rectified=rectified)
    np.testing.assert_allclose(uv_roi, uv_full - [100.0, 40.0], atol=1e-9)
    expected = (uv_roi[:, 0] >= -0.5) & (uv_roi[:, 0] < 639.5) & (uv_roi[:, 1] >= -0.5) & (uv_roi[:, 1] < 479.5)
    np.testing.assert_array_equal(valid_roi, expected)
    np.testing.assert_allclose(both.project(points, rectified=rectified)[0], (uv_full - [100.0, 40.0]) / 2.0, atol=1e-9)
    assert valid_bin.sum() > 0 and valid_roi.sum() < valid_bin.sum()


@pytest.mark.parametrize("model", sorted(MODELS))
def test_undistort_matches_opencv(model: str) -> None:
    cam = PinholeCamera.from_intrinsics(WIDTH, HEIGHT, FX, FY, CX, CY, MODELS[model], model)
    points = _points(3000, 3)
    uv, valid = cam.project(points)
    xd = (uv[valid, 0] - CX) / FX
    yd = (uv[valid, 1] - CY) / FY
    x, y = cam.undistort(xd, yd)
    assert np.isfinite(x).all()
    back = np.stack(cam.distort(x, y), 1)
    np.testing.assert_allclose(back, np.stack([xd, yd], 1), atol=1e-10)
    # Away from the fold radius the inverse is well conditioned: compare with the true point and OpenCV.
    r = np.hypot(points[valid, 0], points[valid, 1]) / points[valid, 2]
    easy = r < 0.8 * min(cam.max_normalised_radius, 1.5)
    truth = points[valid][:, :2] / points[valid][:, 2:3]
    np.testing.assert_allclose(np.stack([x, y], 1)[easy], truth[easy], atol=1e-8)
    D = np.asarray(cam.D)
    if model == "equidistant":
        ref = cv2.fisheye.undistortPoints(uv[valid][easy].reshape(-1, 1, 2), cam.K, D,
                                          criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    else:
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
        pixels = uv[valid][easy].reshape(-1, 1, 2)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4 (Ubuntu 24.04's python3-opencv)
            ref = cv2.undistortPointsIter(pixels, cam.K, D, None, None, criteria)
        else:  # OpenCV 5 folded the criteria into undistortPoints
            ref = cv2.undistortPoints(pixels, cam.K, D, None, None, None, criteria)
    np.testing.assert_allclose(np.stack([x, y], 1)[easy], ref.reshape(-1, 2), atol=1e-6)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_pixel_rays_reproject_onto_their_pixels(model: str) -> None:
    cam = PinholeCamera(320, 256, [[225.0, 0, 160.2], [0, 226.0, 127.8], [0, 0, 1]], MODELS[model], model,
                        None, None, 1, 1, (0, 0, 0, 0, False))
    rays = cam.pixel_rays()
    assert rays.shape == (256, 320, 3)
    has_ray = np.isfinite(rays).all(axis=-1)
    np.testing.assert_allclose(np.linalg.norm(rays[has_ray], axis=-1), 1.0)
    uv, _ = cam.project(rays[has_ray])
    v, u = np.nonzero(has_ray)
    np.testing.assert_allclose(uv, np.stack([u, v], 1).astype(float), atol=1e-6)
    assert has_ray.mean() > 0.9


def test_rectified_pixel_rays() -> None:
    R = rotation_from_rpy(0.02, 0.0, -0.01)
    P = np.array([[200.0, 0, 150.0, 0], [0, 200.0, 120.0, 0], [0, 0, 1.0, 0]])
    cam = PinholeCamera(300, 240, [[210.0, 0, 151, ], [0, 210.0, 119], [0, 0, 1]], MODELS["plumb_bob"], "plumb_bob", R, P)
    rays = cam.pixel_rays(rectified=True)
    uv, valid = cam.project(rays.reshape(-1, 3), rectified=True)
    v, u = np.mgrid[0:240, 0:300]
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1).astype(float), atol=1e-9)


def test_equality_and_immutability() -> None:
    a = PinholeCamera.from_intrinsics(640, 480, 500, 500, 320, 240, MODELS["plumb_bob"])
    b = PinholeCamera.from_intrinsics(640, 480, 500, 500, 320, 240, MODELS["plumb_bob"])
    assert a == b and a != PinholeCamera.from_intrinsics(640, 480, 501, 500, 320, 240)
    with pytest.raises(ValueError):
        a.K[0, 0] = 1.0
    with pytest.raises(AttributeError):
        a.width = 3  # type: ignore[misc]


K_OK = [[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(K=np.zeros((3, 3))),
        dict(K=[[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]]),
        dict(K=[[500.0, 0, 320], [0, 500.0, 240], [0, 0, 0]]),
        dict(K=[1, 2, 3]),
        dict(K=[[-500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        dict(distortion_model="kannala_brandt_9"),
        dict(D=(0.1, 0.2, 0.0)),
        dict(D=(0.1,) * 5, distortion_model="equidistant"),
        dict(D=(0.1,) * 5, distortion_model="rational_polynomial"),
        dict(D=(0.1,) * 4 + (0.0,) * 7 + (0.01,), distortion_model="plumb_bob"),  # a thin-prism term
        dict(D=(0.1,) * 14, distortion_model="rational_polynomial"),  # thin prism and tilt
        dict(D=(np.inf, 0, 0, 0, 0)),
        dict(D=(0.1, 0, 0, 0, 0), distortion_model=""),
        dict(width=0),
        dict(height=0),
        dict(width=-3),
        dict(width=2.5),
        dict(R=np.diag([1.0, 1.0, 2.0])),
        dict(R=np.diag([1.0, 1.0, -1.0])),
        dict(P=np.full((3, 4), np.nan)),
        dict(P=np.zeros(5)),
        dict(roi=(600, 0, 100, 100, False)),
        dict(roi=(5, 5, 0, 0, False)),
        dict(roi=(0, 0)),
        dict(binning_x=-1),
        dict(binning_x=2000),
    ],
)
def test_bad_camera_info_raises(kwargs: dict) -> None:
    args = dict(width=640, height=480, K=K_OK, D=(), distortion_model="plumb_bob")
    args.update(kwargs)
    with pytest.raises(CameraInfoError):
        PinholeCamera(**args)


def test_coefficient_counts_opencv_accepts_are_normalised_and_project_like_opencv() -> None:
    k1, k2, p1, p2, k3, k4, k5, k6 = MODELS["rational_polynomial"]
    cases = [
        ("plumb_bob", (k1, k2, p1, p2), "plumb_bob", (k1, k2, p1, p2, 0.0)),
        ("plumb_bob", (k1, k2, p1, p2, k3, 0.0, 0.0, 0.0), "plumb_bob", (k1, k2, p1, p2, k3)),
        ("plumb_bob", (k1, k2, p1, p2, k3, k4, k5, k6), "rational_polynomial", (k1, k2, p1, p2, k3, k4, k5, k6)),
        ("rational_polynomial", (k1, k2, p1, p2, k3, k4, k5, k6) + (0.0,) * 6, "rational_polynomial",
         (k1, k2, p1, p2, k3, k4, k5, k6)),
        ("rational_polynomial", (k1, k2, p1, p2, k3, k4, k5, k6) + (0.0,) * 4, "rational_polynomial",
         (k1, k2, p1, p2, k3, k4, k5, k6)),
    ]
    points = _points(2000)
    for model, given, expected_model, expected_D in cases:
        cam = PinholeCamera(width=WIDTH, height=HEIGHT, K=np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1]]), D=given,
                            distortion_model=model)
        assert (cam.distortion_model, cam.D) == (expected_model, expected_D), (model, len(given))
        uv, valid = cam.project(points)
        reference, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), cam.K, np.asarray(given, np.float64))
        np.testing.assert_allclose(uv[valid], reference.reshape(-1, 2)[valid], atol=1e-6)


def test_zero_P_only_fails_for_rectified_projection() -> None:
    cam = PinholeCamera(640, 480, K_OK, (), "plumb_bob", np.eye(3), np.zeros((3, 4)))
    assert cam.project(np.array([[0.0, 0.0, 1.0]]))[1][0]
    with pytest.raises(CameraInfoError):
        cam.project(np.array([[0.0, 0.0, 1.0]]), rectified=True)
    with pytest.raises(CameraInfoError):
        cam.pixel_rays(rectified=True)


def test_bad_points_raise() -> None:
    cam = PinholeCamera(640, 480, K_OK)
    for bad in (np.zeros((4, 2)), np.zeros(3), np.array([["a", "b", "c"]])):
        with pytest.raises(PointCloudFormatError):
            cam.project(bad)
    uv, valid = cam.project(np.zeros((0, 3)))
    assert uv.shape == (0, 2) and valid.shape == (0,)


# ---------------------------------------------------------------- CameraInfo messages

def _calibrated_camera() -> PinholeCamera:
    # Numbers in the layout camera_calibration writes for a 1280x1024 camera with a small rectification.
    return PinholeCamera(
        1280, 1024,
        [[1139.6, 0.0, 634.2], [0.0, 1141.8, 518.9], [0.0, 0.0, 1.0]],
        (-0.2109, 0.0871, -0.0004, 0.0007, -0.0162), "plumb_bob",
        rotation_from_rpy(0.001, -0.002, 0.0005),
        [[1101.3, 0.0, 640.7, 0.0], [0.0, 1101.3, 516.1, 0.0], [0.0, 0.0, 1.0, 0.0]],
        2, 2, (64, 32, 1024, 960, True),
    )


def test_camera_info_round_trip_rclpy_and_rosbags() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import CameraInfo

    from weedseg_ros.msgs.camera_info import camera_info_to_model, model_to_camera_info
    from weedseg_ros.msgs.time import stamp_to_ns

    cam = _calibrated_camera()
    msg = model_to_camera_info(cam, "camera_optical", 1_234_567_890_123)
    assert msg.header.frame_id == "camera_optical" and stamp_to_ns(msg.header.stamp) == 1_234_567_890_123
    assert list(msg.d) == list(cam.D) and msg.roi.width == 1024 and msg.roi.do_rectify and msg.binning_x == 2
    assert camera_info_to_model(msg) == cam
    wire = serialize_message(msg)
    assert camera_info_to_model(deserialize_message(wire, CameraInfo)) == cam
    duck = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(wire, "sensor_msgs/msg/CameraInfo")
    decoded = camera_info_to_model(duck)
    assert decoded == cam and decoded.image_size == (512, 480)
    points = _points(2000, 5)
    for rectified in (False, True):
        np.testing.assert_array_equal(decoded.project(points, rectified=rectified)[0], cam.project(points, rectified=rectified)[0])


def test_camera_info_errors() -> None:
    from sensor_msgs.msg import CameraInfo

    from weedseg_ros.msgs.camera_info import camera_info_to_model, model_to_camera_info

    good = model_to_camera_info(_calibrated_camera(), "c", 0)
    assert camera_info_to_model(good).project(np.array([[0.0, 0.0, 1.0]]), rectified=True)[1][0]

    def broken(**changes: object) -> CameraInfo:
        msg = model_to_camera_info(_calibrated_camera(), "c", 0)
        for key, value in changes.items():
            setattr(msg, key, value)
        return msg

    uncalibrated = CameraInfo()  # what a driver without calibration publishes: all zeros
    for bad in (uncalibrated, broken(k=np.zeros(9)), broken(distortion_model="fisheye624"), broken(d=[0.1, 0.2]),
                broken(width=0), broken(height=0), broken(k=np.full(9, np.nan)), object()):
        with pytest.raises(CameraInfoError):
            camera_info_to_model(bad)
    no_p = camera_info_to_model(broken(p=np.zeros(12)))
    with pytest.raises(CameraInfoError):
        no_p.project(np.zeros((1, 3)) + [0, 0, 1], rectified=True)

    class Duck:
        width, height, distortion_model, binning_x, binning_y = 640, 480, "plumb_bob", 0, 0
        k = [500.0, 0, 320, 0, 500.0, 240, 0, 0, 1]
        d = [0.0] * 5
        r = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        p = [500.0, 0, 320, 0, 0, 500.0, 240, 0, 0, 0, 1, 0]

        class roi:  # noqa: N801 - mirrors the message field
            x_offset = y_offset = width = height = 0
            do_rectify = False

    assert camera_info_to_model(Duck()).image_size == (640, 480)
    for name, value in (("k", [1.0] * 8), ("p", [1.0] * 11), ("d", "abc"), ("width", 640.0), ("distortion_model", 3),
                        ("roi", None), ("r", [[1, 0], [0, 1]])):
        duck = Duck()
        setattr(duck, name, value)
        with pytest.raises(CameraInfoError):
            camera_info_to_model(duck)
    with pytest.raises(CameraInfoError):
        model_to_camera_info(_calibrated_camera(), "c", 2**80)
    with pytest.raises(CameraInfoError):
        model_to_camera_info("camera", "c", 0)  # type: ignore[arg-type]


def test_camera_info_decoder_reuses_the_model_of_an_unchanged_camera_and_refuses_a_bad_one() -> None:
    from weedseg_ros.msgs.camera_info import CameraInfoDecoder, camera_info_to_model, model_to_camera_info

    camera = PinholeCamera(width=640, height=480, K=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
                           D=(0.1, -0.05, 0.0, 0.0, 0.0), distortion_model="plumb_bob")
    decode = CameraInfoDecoder()
    first = decode(model_to_camera_info(camera, "camera", 1_000))
    assert first == camera
    assert decode(model_to_camera_info(camera, "camera", 2_000)) is first  # same camera, later stamp
    changed = model_to_camera_info(camera, "camera", 3_000)
    changed.k[0] = 510.0
    second = decode(changed)
    assert second is not first and second == camera_info_to_model(changed) and second.K[0, 0] == 510.0
    broken = model_to_camera_info(camera, "camera", 4_000)
    broken.k[0] = float("nan")
    with pytest.raises(CameraInfoError):
        decode(broken)
    with pytest.raises(CameraInfoError):  # a refused message is not remembered as the camera
        decode(broken)
    assert decode(changed) == second
