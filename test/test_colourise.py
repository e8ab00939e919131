"""Colouriser and colour packing on synthetic scenes with exactly known visibility and colours.

The scene is a ground plane z = 0 (odom) with a ball resting on it, seen from a camera 1 m above the
ground, pitched 15 degrees.  The image is rendered by ray-casting the same scene through every pixel
(``PinholeCamera.pixel_rays``), so each pixel's colour is that of the surface the pixel sees: ground
colour encodes the (x, y) position (red/blue ramps, no green), the ball is green.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.colour import pack_rgb_float, pack_rgb_u32, unpack_rgb
from weedseg_ros.core.colourise import Colouriser, ColouriserConfig
from weedseg_ros.core.config import replace
from weedseg_ros.core.transforms import invert_transform, make_transform, rotation_from_rpy
from weedseg_ros.errors import ConfigError, ImageFormatError, PointCloudFormatError, TransformError

WIDTH, HEIGHT = 640, 480
BALL_CENTRE = np.array([0.12, 0.05, 0.2])
BALL_RADIUS = 0.2
BALL_RGB = np.array([30, 220, 40], dtype=np.uint8)
GROUND_X = (-0.9, 0.9)
GROUND_Y = (-0.7, 0.7)



def flagging(**changes) -> ColouriserConfig:
    """A config that keeps every point and flags it (``visible``) instead of dropping it (the default)."""
    return ColouriserConfig(drop_invalid=False, **changes)

def pinhole(**kwargs) -> PinholeCamera:
    return PinholeCamera.from_intrinsics(WIDTH, HEIGHT, 500.0, 500.0, 319.5, 239.5, **kwargs)


def camera_pose() -> np.ndarray:
    """T_odom_cam: 1 m above the ground, optical axis down, pitched 15 degrees about the image x axis."""
    looking_down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    tilt = rotation_from_rpy(np.radians(15.0), 0.0, 0.0)  # rotation about the camera's x axis
    return make_transform(looking_down @ tilt, [0.0, -0.1, 1.0])


def ground_colour(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    red = np.clip(np.rint(255 * (x - GROUND_X[0]) / (GROUND_X[1] - GROUND_X[0])), 0, 255)
    blue = np.clip(np.rint(255 * (y - GROUND_Y[0]) / (GROUND_Y[1] - GROUND_Y[0])), 0, 255)
    return np.stack([red, np.zeros_like(red), blue], axis=-1).astype(np.uint8)


def ball_hit(origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance along unit ``directions`` to the first ball intersection (inf if none)."""
    offset = origin - BALL_CENTRE
    b = directions @ offset
    disc = b * b - (offset @ offset - BALL_RADIUS**2)
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    return np.where((disc > 0) & (t > 0), t, np.inf)


def render(camera: PinholeCamera, T_odom_cam: np.ndarray, *, rectified: bool = False) -> np.ndarray:
    """Ray-cast the ground + ball scene into an RGB image."""
    rays = camera.pixel_rays(rectified=rectified).reshape(-1, 3) @ T_odom_cam[:3, :3].T
    origin = T_odom_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(rays[:, 2] < 0, -origin[2] / rays[:, 2], np.inf)
    t_ball = ball_hit(origin, rays)
    hit = origin + rays * np.minimum(t_ground, t_ball)[:, None]
    image = np.zeros((rays.shape[0], 3), dtype=np.uint8)
    on_ground = np.isfinite(t_ground) & (t_ground <= t_ball)
    image[on_ground] = ground_colour(hit[on_ground, 0], hit[on_ground, 1])
    image[np.isfinite(t_ball) & (t_ball < t_ground)] = BALL_RGB
    return image.reshape(camera.image_size[1], camera.image_size[0], 3)


def fibonacci_ball(spacing: float) -> np.ndarray:
    count = int(4 * np.pi * BALL_RADIUS**2 / spacing**2)
    k = np.arange(count) + 0.5
    polar = np.arccos(1 - 2 * k / count)
    azimuth = np.pi * (1 + 5**0.5) * k
    unit = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], 1)
    return BALL_CENTRE + BALL_RADIUS * unit


CLOUD_DTYPE = np.dtype(
    [("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("ring", "u2"), ("gt_label", "u1"), ("time", "f8")]
)


def scene_cloud(ground_step: float = 0.005, ball_spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Structured cloud (ground grid + ball surface) and a bool array 'is a ball point'."""
    gx, gy = np.meshgrid(np.arange(*GROUND_X, ground_step), np.arange(*GROUND_Y, ground_step))
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    ball = fibonacci_ball(ball_spacing)
    points = np.vstack([ground, ball])
    cloud = np.zeros(points.shape[0], dtype=CLOUD_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = points.T
    cloud["intensity"] = np.arange(points.shape[0]) % 97
    cloud["ring"] = np.arange(points.shape[0]) % 16
    cloud["gt_label"] = np.r_[np.zeros(ground.shape[0]), np.ones(ball.shape[0])]
    cloud["time"] = np.arange(points.shape[0]) * 1e-6
    return cloud, cloud["gt_label"] == 1


def truly_hidden(cloud: np.ndarray, T_odom_cam: np.ndarray) -> np.ndarray:
    """Ground truth: the ray from the camera to the point meets the ball clearly before the point."""
    origin = T_odom_cam[:3, 3]
    points = np.stack([cloud["x"], cloud["y"], cloud["z"]], 1).astype(np.float64)
    offset = points - origin
    distance = np.linalg.norm(offset, axis=1)
    return ball_hit(origin, offset / distance[:, None]) < distance - 0.005


def silhouette_distance_px(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Pixel distance of (u, v) to the nearest pixel that sees the ball in the rendered ``image``."""
    from scipy.ndimage import distance_transform_edt

    not_ball = ~np.all(image == BALL_RGB, axis=2)
    distance = distance_transform_edt(not_ball)
    col = np.clip(np.rint(u).astype(int), 0, WIDTH - 1)
    row = np.clip(np.rint(v).astype(int), 0, HEIGHT - 1)
    return distance[row, col]


@pytest.fixture(scope="module")
def scene():
    camera = pinhole()
    T_odom_cam = camera_pose()
    cloud, is_ball = scene_cloud()
    image = render(camera, T_odom_cam)
    return camera, T_odom_cam, cloud, is_ball, image


# ---------------------------------------------------------------- colour packing


def test_pack_rgb_known_values_and_float_bit_view():
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [18, 52, 86]], dtype=np.uint8)
    words = pack_rgb_u32(rgb)
    assert words.dtype == np.uint32
    assert words.tolist() == [0xFF0000, 0x00FF00, 0x0000FF, 0x123456]
    floats = pack_rgb_float(rgb)
    assert floats.dtype == np.float32 and floats.view(np.uint32).tolist() == words.tolist()
    assert not np.any(np.isnan(floats))


@given(hnp.arrays(np.uint8, st.tuples(st.integers(0, 50), st.just(3))))
def test_pack_unpack_round_trip(rgb):
    assert np.array_equal(unpack_rgb(pack_rgb_float(rgb)), rgb)
    assert np.array_equal(unpack_rgb(pack_rgb_u32(rgb)), rgb)


def test_unpack_ignores_alpha_and_accepts_big_endian_floats():
    assert unpack_rgb(np.array([0xFF123456], dtype=np.uint32)).tolist() == [[0x12, 0x34, 0x56]]
    big_endian = pack_rgb_float(np.array([[1, 2, 3]], dtype=np.uint8)).astype(">f4")
    assert unpack_rgb(big_endian).tolist() == [[1, 2, 3]]


@pytest.mark.parametrize(
    "bad", [np.zeros((4, 2), np.uint8), np.zeros((4, 3), np.float32), np.full((1, 3), 256, np.int32)]
)
def test_pack_rejects_bad_colours(bad):
    with pytest.raises(PointCloudFormatError):
        pack_rgb_u32(bad)


def test_unpack_rejects_other_dtypes():
    with pytest.raises(PointCloudFormatError):
        unpack_rgb(np.zeros(3, dtype=np.float64))


# ---------------------------------------------------------------- occlusion and colours


def colourise(scene, config=None, cloud=None):
    camera, T_odom_cam, scene_points, _, image = scene
    colouriser = Colouriser(config or flagging())
    out = colouriser.colourise(scene_points if cloud is None else cloud, image, camera, invert_transform(T_odom_cam))
    return out, colouriser.last_stats


@pytest.mark.parametrize("cell_px", [1, 2, 4])
def test_ground_hidden_by_the_ball_is_occluded_and_never_takes_its_colour(scene, cell_px):
    camera, T_odom_cam, cloud, is_ball, _ = scene
    out, stats = colourise(scene, flagging(zbuffer_cell_px=cell_px))
    visible = out["visible"].astype(bool)
    hidden_ground = truly_hidden(cloud, T_odom_cam) & ~is_ball
    assert hidden_ground.sum() > 5000  # the scene really has soil under the ball
    assert not np.any(visible[hidden_ground])
    assert np.all(out["rgb"][hidden_ground].view(np.uint32) == 0)
    green = unpack_rgb(out["rgb"])[:, 1]
    assert not np.any(green[visible & ~is_ball])  # no visible soil point took the ball's colour
    assert stats.occluded == np.count_nonzero(out["visible"] == 0) - (stats.points - stats.in_image)


def test_without_the_occlusion_test_hidden_ground_takes_the_ball_colour(scene):
    _, T_odom_cam, cloud, is_ball, _ = scene
    out, stats = colourise(scene, flagging(occlusion_test=False))
    hidden_ground = truly_hidden(cloud, T_odom_cam) & ~is_ball
    green = unpack_rgb(out["rgb"][hidden_ground])[:, 1]
    assert np.mean(green == BALL_RGB[1]) > 0.99
    assert stats.occluded == 0


def test_back_of_the_ball_is_occluded_by_its_front(scene):
    _, T_odom_cam, cloud, is_ball, _ = scene
    out, _ = colourise(scene)
    back = is_ball & truly_hidden(cloud, T_odom_cam)
    assert back.sum() > 1000 and not np.any(out["visible"][back])


def test_visible_points_get_the_colour_of_their_own_surface(scene):
    camera, T_odom_cam, cloud, is_ball, image = scene
    out, _ = colourise(scene)
    visible = out["visible"].astype(bool)
    rgb = unpack_rgb(out["rgb"]).astype(int)
    ground = visible & ~is_ball
    expected = ground_colour(cloud["x"][ground].astype(float), cloud["y"][ground].astype(float)).astype(int)
    assert np.abs(rgb[ground] - expected).max() <= 1  # the ramps change < 1 level per pixel
    ball = visible & is_ball
    assert np.mean(np.all(rgb[ball] == BALL_RGB, axis=1)) > 0.98  # the rest sit on the limb's pixels
    # Away from the ball's silhouette every in-image ground point is visible (no false occlusion) ...
    distance = silhouette_distance_px(image, out["u"], out["v"])
    in_image = (np.isfinite(out["u"]) & (out["u"] >= -0.5) & (out["u"] < WIDTH - 0.5)
                & (out["v"] >= -0.5) & (out["v"] < HEIGHT - 0.5))
    far_ground = ~is_ball & in_image & (distance > 2 * ColouriserConfig().max_splat_px)
    assert far_ground.sum() > 20000 and np.all(visible[far_ground])
    # ... and the ball's front, except at grazing view angles on its limb, is visible.
    points = np.stack([cloud["x"], cloud["y"], cloud["z"]], 1).astype(np.float64)
    normals = (points - BALL_CENTRE) / BALL_RADIUS
    to_camera = T_odom_cam[:3, 3] - points
    cos_incidence = np.sum(normals * to_camera, axis=1) / np.linalg.norm(to_camera, axis=1)
    facing = is_ball & (cos_incidence > np.cos(np.radians(70)))
    assert facing.sum() > 1000 and np.all(visible[facing])


def test_sparse_foreground_still_occludes(scene):
    camera, T_odom_cam, _, _, image = scene
    cloud, is_ball = scene_cloud(ground_step=0.01, ball_spacing=0.018)  # ball points ~15 px apart
    hidden_ground = truly_hidden(cloud, T_odom_cam) & ~is_ball
    out = Colouriser(flagging()).colourise(cloud, image, camera, invert_transform(T_odom_cam))
    assert not np.any(out["visible"][hidden_ground])
    no_splat = flagging(splat_radius_m=0.0, min_splat_px=0, max_splat_px=0)
    leaky = Colouriser(no_splat).colourise(cloud, image, camera, invert_transform(T_odom_cam))
    assert np.mean(leaky["visible"][hidden_ground]) > 0.5  # the z-buffer alone lets soil show through


def test_drop_invalid_keeps_only_visible_points(scene):
    flagged, _ = colourise(scene)
    dropped, stats = colourise(scene, ColouriserConfig(drop_invalid=True))
    assert "visible" not in dropped.dtype.names
    assert dropped.size == stats.visible == np.count_nonzero(flagged["visible"])
    keep = flagged["visible"].astype(bool)
    for name in dropped.dtype.names:
        assert np.array_equal(dropped[name], flagged[name][keep], equal_nan=True)


def test_fields_are_preserved_and_added_with_the_right_types(scene):
    _, _, cloud, _, _ = scene
    out, stats = colourise(scene)
    for name in CLOUD_DTYPE.names:
        assert out.dtype[name] == CLOUD_DTYPE[name] and np.array_equal(out[name], cloud[name])
    assert out.dtype["rgb"] == np.float32 and out.dtype["u"] == np.float32 and out.dtype["v"] == np.float32
    assert out.dtype["visible"] == np.uint8
    assert stats.points == stats.non_finite + stats.behind_camera + stats.outside_image + stats.in_image
    assert stats.in_image == stats.occluded + stats.visible
    assert stats.outside_image > 0  # the ground extends beyond the field of view


def test_an_existing_rgb_field_of_another_type_is_replaced(scene):
    camera, T_odom_cam, _, _, image = scene
    cloud = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("rgb", "u4")])
    cloud["rgb"] = 0xFFFFFF
    cloud["x"], cloud["y"] = [0.0, 0.3, 5.0], [0.0, 0.0, 0.0]
    out = Colouriser(flagging()).colourise(cloud, image, camera, invert_transform(T_odom_cam))
    assert out.dtype["rgb"] == np.float32
    assert unpack_rgb(out["rgb"][out["visible"] == 0]).tolist() == [[0, 0, 0]]  # x=5 m is out of view


def test_organized_cloud_keeps_its_shape(scene):
    _, _, cloud, _, _ = scene
    grid = cloud[: 300 * 200].reshape(200, 300)
    out, _ = colourise(scene, cloud=grid)
    flat, _ = colourise(scene, cloud=grid.reshape(-1))
    assert out.shape == (200, 300)
    assert np.array_equal(out.reshape(-1)["rgb"], flat["rgb"])


def test_empty_cloud(scene):
    out, stats = colourise(scene, cloud=np.zeros(0, dtype=CLOUD_DTYPE))
    assert out.size == 0 and {"rgb", "u", "v", "visible"} <= set(out.dtype.names)
    assert stats.points == 0 and stats.visible == 0


def test_all_points_behind_the_camera(scene):
    _, _, cloud, _, _ = scene
    above = cloud.copy()
    above["z"] = 2.0  # the camera is at 1 m, looking down
    out, stats = colourise(scene, cloud=above)
    assert stats.behind_camera == above.size and stats.visible == 0 and stats.in_image == 0
    assert not np.any(out["visible"]) and np.all(out["rgb"].view(np.uint32) == 0)
    assert np.all(np.isnan(out["u"])) and np.all(np.isnan(out["v"]))
    dropped, _ = colourise(scene, ColouriserConfig(drop_invalid=True), cloud=above)
    assert dropped.size == 0


def test_non_finite_points_are_counted_and_not_coloured(scene):
    _, _, cloud, _, _ = scene
    broken = cloud[:1000].copy()
    broken["x"][:10] = np.nan
    out, stats = colourise(scene, cloud=broken)
    assert stats.non_finite == 10 and not np.any(out["visible"][:10])


# ---------------------------------------------------------------- projection modes and sampling


def coordinate_image(width: int, height: int) -> np.ndarray:
    """Each pixel stores its own column and row (low bytes in R, G; high bits in B)."""
    col, row = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([col % 256, row % 256, (col // 256) * 4 + row // 256], axis=-1).astype(np.uint8)


def decode(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rgb = rgb.astype(int)
    return rgb[:, 0] + 256 * (rgb[:, 2] // 4), rgb[:, 1] + 256 * (rgb[:, 2] % 4)


def distorted_camera() -> PinholeCamera:
    K = np.array([[500.0, 0.0, 322.0], [0.0, 505.0, 236.0], [0.0, 0.0, 1.0]])
    R = rotation_from_rpy(0.01, -0.02, 0.005)
    P = np.array([[430.0, 0.0, 318.0, 0.0], [0.0, 430.0, 241.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return PinholeCamera(WIDTH, HEIGHT, K, (-0.28, 0.09, 0.001, -0.0015, -0.01), "plumb_bob", R, P)


def random_points_in_view(count: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 3.0, count)
    points = np.stack([rng.uniform(-0.6, 0.6, count) * depth, rng.uniform(-0.45, 0.45, count) * depth, depth], 1)
    cloud = np.zeros(count, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    cloud["x"], cloud["y"], cloud["z"] = points.T
    return cloud


@pytest.mark.parametrize("rectified", [False, True])
def test_raw_and_rectified_projection_sample_the_pixel_they_project_to(rectified):
    camera = distorted_camera()
    cloud = random_points_in_view(5000)
    config = flagging(rectified=rectified, occlusion_test=False)
    out = Colouriser(config).colourise(cloud, coordinate_image(WIDTH, HEIGHT), camera, np.eye(4))
    points = np.stack([cloud["x"], cloud["y"], cloud["z"]], 1)
    uv, valid = camera.project(points, rectified=rectified, min_depth=config.min_depth)
    visible = out["visible"].astype(bool)
    assert np.array_equal(visible, valid) and visible.sum() > 3000
    np.testing.assert_allclose(out["u"][visible], uv[visible, 0], atol=1e-3)
    np.testing.assert_allclose(out["v"][visible], uv[visible, 1], atol=1e-3)
    col, row = decode(unpack_rgb(out["rgb"][visible]))
    assert np.array_equal(col, np.clip(np.rint(uv[visible, 0]), 0, WIDTH - 1).astype(int))
    assert np.array_equal(row, np.clip(np.rint(uv[visible, 1]), 0, HEIGHT - 1).astype(int))


def test_raw_and_rectified_differ_for_a_distorted_camera():
    camera = distorted_camera()
    cloud = random_points_in_view(2000)
    raw = Colouriser(flagging(occlusion_test=False)).colourise(cloud, coordinate_image(WIDTH, HEIGHT), camera, np.eye(4))
    rect = Colouriser(flagging(occlusion_test=False, rectified=True)).colourise(
        cloud, coordinate_image(WIDTH, HEIGHT), camera, np.eye(4)
    )
    both = (raw["visible"] & rect["visible"]).astype(bool)
    assert np.median(np.hypot(raw["u"][both] - rect["u"][both], raw["v"][both] - rect["v"][both])) > 5.0


def test_rectified_scene_render_matches_rectified_colours():
    # Render the ground + ball scene into the rectified image and colour with rectified=True.
    camera = distorted_camera()
    T_odom_cam = camera_pose()
    image = render(camera, T_odom_cam, rectified=True)
    cloud, is_ball = scene_cloud(ground_step=0.01)
    out = Colouriser(flagging(rectified=True)).colourise(cloud, image, camera, invert_transform(T_odom_cam))
    visible = out["visible"].astype(bool)
    ground = visible & ~is_ball
    expected = ground_colour(cloud["x"][ground].astype(float), cloud["y"][ground].astype(float)).astype(int)
    assert ground.sum() > 5000
    assert np.abs(unpack_rgb(out["rgb"][ground]).astype(int) - expected).max() <= 1
    assert not np.any(visible[truly_hidden(cloud, T_odom_cam) & ~is_ball])


def test_bilinear_interpolates_between_pixels_and_nearest_does_not():
    camera = pinhole()
    col, row = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    ramp = np.stack([np.minimum(2 * col, 255), np.minimum(2 * row, 255), np.zeros_like(col)], -1).astype(np.uint8)
    rng = np.random.default_rng(5)
    u, v = rng.uniform(5, 120, 3000), rng.uniform(5, 120, 3000)  # where the ramps are not clipped
    cloud = np.zeros(u.size, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    cloud["z"] = 1.5
    cloud["x"] = (u - 319.5) / 500.0 * 1.5
    cloud["y"] = (v - 239.5) / 500.0 * 1.5
    base = flagging(occlusion_test=False)
    bilinear = Colouriser(replace(base, sampling="bilinear")).colourise(cloud, ramp, camera, np.eye(4))
    nearest = Colouriser(base).colourise(cloud, ramp, camera, np.eye(4))
    red_bilinear = unpack_rgb(bilinear["rgb"])[:, 0].astype(float)
    red_nearest = unpack_rgb(nearest["rgb"])[:, 0].astype(float)
    assert np.abs(red_bilinear - 2 * u).max() <= 0.5 + 1e-3
    assert np.all(red_nearest % 2 == 0) and np.abs(red_nearest - 2 * u).max() > 0.9


# ---------------------------------------------------------------- bad input


def test_bad_inputs_raise_typed_errors(scene):
    camera, T_odom_cam, cloud, _, image = scene
    colouriser = Colouriser()
    T = invert_transform(T_odom_cam)
    with pytest.raises(ImageFormatError):
        colouriser.colourise(cloud, image[:-1], camera, T)
    with pytest.raises(ImageFormatError):
        colouriser.colourise(cloud, image[..., 0], camera, T)
    with pytest.raises(ImageFormatError):
        colouriser.colourise(cloud, image.astype(np.float32), camera, T)
    with pytest.raises(TransformError):
        colouriser.colourise(cloud, image, camera, np.eye(3))
    with pytest.raises(TransformError):
        colouriser.colourise(cloud, image, camera, 2 * np.eye(4))
    with pytest.raises(PointCloudFormatError):
        colouriser.colourise(np.zeros(3, dtype=[("x", "f4"), ("y", "f4")]), image, camera, T)


@pytest.mark.parametrize(
    "changes",
    [dict(sampling="cubic"), dict(zbuffer_cell_px=0), dict(min_splat_px=10, max_splat_px=5),
     dict(depth_tolerance_rel=-0.1), dict(rectified=1)],
)
def test_bad_config_raises(changes):
    with pytest.raises(ConfigError):
        ColouriserConfig(**changes)


def test_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        ColouriserConfig().rectified = True  # type: ignore[misc]


def test_binned_camera_uses_the_published_image_size():
    K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
    binned = PinholeCamera(WIDTH, HEIGHT, K, (), "plumb_bob", None, None, 2, 2)
    cloud = random_points_in_view(2000)
    small = coordinate_image(WIDTH // 2, HEIGHT // 2)
    out = Colouriser(flagging(occlusion_test=False)).colourise(cloud, small, binned, np.eye(4))
    visible = out["visible"].astype(bool)
    assert visible.sum() > 1000 and out["u"][visible].max() < WIDTH // 2
    col, row = decode(unpack_rgb(out["rgb"][visible]))
    assert np.array_equal(col, np.clip(np.rint(out["u"][visible]), 0, WIDTH // 2 - 1).astype(int))
    with pytest.raises(ImageFormatError):
        Colouriser(flagging()).colourise(cloud, coordinate_image(WIDTH, HEIGHT), binned, np.eye(4))


def test_default_config_drops_points_without_a_colour(scene):
    camera, T_odom_cam, cloud, _, image = scene
    flagged = Colouriser(flagging()).colourise(cloud, image, camera, invert_transform(T_odom_cam))
    dropped = Colouriser().colourise(cloud, image, camera, invert_transform(T_odom_cam))
    assert ColouriserConfig().drop_invalid
    assert "visible" not in dropped.dtype.names
    assert dropped.shape[0] == np.count_nonzero(flagged["visible"]) < cloud.shape[0]
