"""Simulated field, motion and sensors: determinism, ground-truth consistency, realism checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.core.transforms import invert_transform, rpy_from_rotation
from weedseg_ros.errors import ConfigError
from weedseg_ros.sim.config import (
    CameraConfig, FieldConfig, SimConfig, config_from_dict, config_to_dict, field_preset, sim_config,
)
from weedseg_ros.sim.field import KIND_CODES, generate_field
from weedseg_ros.sim.lidar import VLP16_DTYPE
from weedseg_ros.sim.motion import odometry_drift_bound
from weedseg_ros.sim.raycast import HeightmapRaycaster
from weedseg_ros.sim.simulator import Simulator


def small_config(preset: str = "boxwood", sensor: str = "vlp16", *, seconds: float = 8.0, seed: int = 5,
                 day: int = 3, range_noise: float | None = None, **field: object) -> SimConfig:
    """A short drive with a small camera (fast) over a field just long enough."""
    config = sim_config(preset, sensor, seconds=seconds, seed=seed, day=day, length=8.0, **field)
    camera = dataclasses.replace(config.camera, width=192, height=144)
    changes: dict[str, object] = {"camera": camera}
    if range_noise is not None:
        changes["vlp16"] = dataclasses.replace(config.vlp16, range_noise=range_noise, dropout=0.0)
        changes["linescan"] = dataclasses.replace(config.linescan, range_noise=range_noise, dropout=0.0)
    return dataclasses.replace(config, **changes)


@pytest.fixture(scope="module")
def boxwood_exact() -> Simulator:
    """Boxwood field, lidar without range noise/dropouts so geometry can be checked exactly."""
    return Simulator(small_config("boxwood", range_noise=0.0))


@pytest.fixture(scope="module")
def sugarbeet() -> Simulator:
    return Simulator(small_config("sugarbeet", seed=11, day=4))


def world_points(sim: Simulator, frame) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of a VLP-16 scan's valid points (each moved with the pose at its own firing)."""
    cloud = frame.cloud.reshape(-1)
    valid = np.isfinite(cloud["x"])
    pts = cloud[valid]
    t = sim.lidar_time(frame.index) + pts["time"].astype(np.float64)
    T = sim.true_poses(t) @ sim.T_base_lidar
    local = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float64)
    return np.einsum("nij,nj->ni", T[:, :3, :3], local) + T[:, :3, 3], pts


# ------------------------------------------------------------------------------------------ config
def test_config_validation_and_round_trip() -> None:
    with pytest.raises(ConfigError):
        FieldConfig(preset="maize")
    with pytest.raises(ConfigError):
        FieldConfig(cell=1.0)
    with pytest.raises(ConfigError):
        CameraConfig(distortion=(0.1, 0.2))
    with pytest.raises(ConfigError):
        SimConfig(seconds=60.0)  # 24 m of drive on a 12 m field
    with pytest.raises(ConfigError):
        field_preset("potato")
    config = small_config("sugarbeet", "linescan")
    assert config_from_dict(config_to_dict(config)) == config
    assert config.field.row_spacing == 0.5 and config.linescan.rate == 25.0


# ------------------------------------------------------------------------------------------ field
def test_field_is_deterministic_and_seed_day_matter() -> None:
    config = field_preset("boxwood", seed=7, day=1, length=4.0, width=2.0)
    a, b = generate_field(config), generate_field(config)
    for name in ("height", "ground", "label", "instance", "albedo", "reflectivity"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    other_seed = generate_field(dataclasses.replace(config, seed=8))
    assert not np.array_equal(a.label, other_seed.label)
    other_day = generate_field(dataclasses.replace(config, day=2))
    np.testing.assert_array_equal(a.label, other_day.label)  # same plants...
    assert np.abs(a.albedo - other_day.albedo).max() > 0.01  # ...but the soil moisture differs


@pytest.mark.parametrize("preset", ["boxwood", "sugarbeet"])
def test_field_content(preset: str) -> None:
    field = generate_field(field_preset(preset, seed=2, length=6.0))
    counts = np.bincount(field.label.reshape(-1), minlength=4)
    assert all(counts[c] > 0 for c in (SOIL, CROP, WEED, UNKNOWN))
    kinds = set(field.instances["kind"].tolist())
    assert {KIND_CODES["grass"], KIND_CODES["broadleaf"], KIND_CODES["withered"], KIND_CODES["stone"]} <= kinds
    stones = field.instances[field.instances["kind"] == KIND_CODES["stone"]]
    assert np.all(stones["label"] == SOIL)
    stone_cells = np.isin(field.instance, stones["id"])
    assert stone_cells.any() and np.all(field.label[stone_cells] == SOIL)
    assert np.all(field.instance[(field.label == SOIL) & ~stone_cells] == 0)
    # No crop in the wheel lanes; a pothole on the left lane, as deep as configured.
    y = field.y0 + (np.arange(field.shape[0]) + 0.5) * field.cell
    for lane in field.lanes_y:
        assert not (field.label[np.abs(y - lane) < 0.1] == CROP).any()
    px, py, _ = field.potholes[0]
    assert abs(py - field.lanes_y[1]) < 0.05
    assert field.sample_ground(px, py) < -0.8 * field.config.pothole_depth
    # Weeds from seedlings to large, some touching the crop.
    weeds = field.instances[field.instances["label"] == WEED]
    assert weeds["radius"].min() < 0.02 and weeds["radius"].max() > 0.1
    crop = field.instances[field.instances["label"] == CROP]
    gap = np.hypot(weeds["x"][:, None] - crop["x"][None, :], weeds["y"][:, None] - crop["y"][None, :]) - crop["radius"][None, :]
    assert (gap.min(axis=1) < 0.02).sum() >= 3


def test_materials_overlap_between_classes() -> None:
    field = generate_field(field_preset("boxwood", seed=3, length=6.0))
    green = field.albedo[..., 1] / field.albedo.sum(axis=-1)
    weed, crop = green[field.label == WEED], green[field.label == CROP]
    assert np.quantile(weed, 0.9) > np.quantile(crop, 0.1)  # some weed greener than some crop and v.v.
    assert np.quantile(crop, 0.9) > np.quantile(weed, 0.1)
    refl_soil = field.reflectivity[(field.label == SOIL) & (field.instance == 0)]
    refl_withered = field.reflectivity[field.label == UNKNOWN]
    refl_crop = field.reflectivity[field.label == CROP]
    assert refl_crop.mean() > refl_soil.mean() + 0.1  # separable on average
    assert np.quantile(refl_withered, 0.9) > np.quantile(refl_crop, 0.2)  # but overlapping


# ------------------------------------------------------------------------------------------ raycast
def test_raycast_matches_brute_force() -> None:
    field = generate_field(field_preset("boxwood", seed=4, length=3.0, width=2.0))
    caster = HeightmapRaycaster(field.height, field.x0, field.y0, field.cell)
    rng = np.random.default_rng(0)
    n = 300
    origins = np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-0.8, 0.8, n), np.full(n, 1.2)])
    directions = np.column_stack([rng.normal(0, 0.6, n), rng.normal(0, 0.6, n), -np.ones(n)])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    hits = caster.cast(origins, directions)
    ts = np.linspace(0.0, 3.0, 30001)
    checked = 0
    for i in np.flatnonzero(hits.in_map)[:120]:
        p = origins[i] + directions[i] * ts[:, None]
        iy, ix, inside = field.cell_index(p[:, 0], p[:, 1])
        under = inside & (p[:, 2] <= field.height[iy, ix])
        assert under.any()
        assert abs(ts[np.argmax(under)] - hits.t[i]) < 2e-4
        checked += 1
    assert checked > 60
    hit_points = origins + directions * hits.t[:, None]
    m = hits.in_map
    assert np.all(hit_points[m, 2] <= field.height[hits.iy[m], hits.ix[m]].astype(np.float64) + 1e-6)  # float32 marching: ~0.2 um


# ------------------------------------------------------------------------------------------ motion
def test_true_pose_is_the_wheel_contact_plane(boxwood_exact: Simulator) -> None:
    sim = boxwood_exact
    t = np.linspace(0.0, sim.config.seconds, 400)
    T = sim.true_poses(t)
    x, y, yaw, _, _ = sim.trajectory.planar(t)
    contacts = sim.trajectory.wheel_contacts(x, y, yaw)
    # Wheels at their planar offsets around (x, y, yaw).
    cfg = sim.config.robot
    dx, dy = contacts[..., 0] - x[:, None], contacts[..., 1] - y[:, None]
    forward = dx * np.cos(yaw)[:, None] + dy * np.sin(yaw)[:, None]
    left = -dx * np.sin(yaw)[:, None] + dy * np.cos(yaw)[:, None]
    np.testing.assert_allclose(forward, [[cfg.wheelbase / 2] * 2 + [-cfg.wheelbase / 2] * 2] * len(t), atol=1e-9)
    np.testing.assert_allclose(left, [[cfg.track_width / 2, -cfg.track_width / 2] * 2] * len(t), atol=1e-9)
    # base_link's x-y plane is the least-squares plane of the contacts: vertical residuals (+e, -e, -e, +e).
    n = T[:, :3, 2]
    plane_z = T[:, None, 2, 3] - (n[:, None, 0] * (contacts[..., 0] - T[:, None, 0, 3])
                                  + n[:, None, 1] * (contacts[..., 1] - T[:, None, 1, 3])) / n[:, None, 2]
    residual = contacts[..., 2] - plane_z
    np.testing.assert_allclose(residual.sum(axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(residual[:, 0], residual[:, 3], atol=1e-9)
    np.testing.assert_allclose(residual[:, 0], -residual[:, 1], atol=1e-9)
    # Each wheel rests on the terrain: its lowest point is at or above the soil right under it.
    ground = sim.field.sample_ground(contacts[..., 0], contacts[..., 1])
    assert np.all(contacts[..., 2] >= ground - 1e-9)
    # base_link's origin is at the planar pose, z = mean contact height.
    np.testing.assert_allclose(T[:, 0, 3], x)
    np.testing.assert_allclose(T[:, 2, 3], contacts[..., 2].mean(axis=1))
    np.testing.assert_allclose(rpy_from_rotation(T[:, :3, :3])[2], yaw, atol=1e-9)


def test_pothole_makes_a_roll_pitch_event(boxwood_exact: Simulator) -> None:
    sim = boxwood_exact
    t = np.arange(0.0, sim.config.seconds, 0.02)
    T = sim.true_poses(t)
    roll, pitch, _ = rpy_from_rotation(T[:, :3, :3])
    tilt = np.degrees(np.hypot(roll, pitch))
    px = sim.field.potholes[0, 0]
    near = np.abs(T[:, 0, 3] - px) < sim.config.robot.wheelbase
    assert tilt[near].max() > 3.0
    assert np.median(tilt[~near]) < 1.0
    # The pothole is under the left wheels: the robot rolls to the left (REP-103: negative roll).
    assert np.degrees(roll[near].min()) < -2.0 and np.degrees(roll[near].max()) < 1.0


def test_odometry_drifts_within_its_bound(boxwood_exact: Simulator) -> None:
    sim = boxwood_exact
    stamps, odom = sim.odometry()
    assert len(stamps) == int(sim.config.seconds * sim.config.robot.odom_rate)
    assert np.all(np.diff(stamps) == 20_000_000)
    T = sim.true_poses(sim.odom_times)
    _, _, yaw = rpy_from_rotation(T[:, :3, :3])
    distance = sim.config.robot.speed * sim.odom_times
    pos_bound, yaw_bound = odometry_drift_bound(sim.config.robot, distance, sim.odom_times)
    pos_err = np.hypot(odom.x - T[:, 0, 3], odom.y - T[:, 1, 3])
    yaw_err = np.abs(np.angle(np.exp(1j * (odom.yaw - yaw))))
    assert np.all(pos_err <= pos_bound) and np.all(yaw_err <= yaw_bound)
    assert pos_err[-1] > 0.002  # it does drift
    # The odometry has no z/roll/pitch: truth differs from it by the terrain.
    assert np.abs(T[:, 2, 3]).max() > 0.005


def test_imu_orientation_follows_the_truth() -> None:
    config = small_config(seconds=3.0)
    sim = Simulator(dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=True)))
    stamps, imu = sim.imu()
    assert len(stamps) == 300
    from weedseg_ros.core.transforms import quaternion_to_rotation, rotation_angle

    R = quaternion_to_rotation(*imu.quaternion.T)
    truth = sim.true_poses(sim.imu_times)[:, :3, :3]
    err = rotation_angle(np.swapaxes(truth, -1, -2) @ R)
    assert np.median(err) < 0.02
    np.testing.assert_allclose(np.linalg.norm(imu.linear_acceleration, axis=1), 9.80665, atol=0.3)


# ------------------------------------------------------------------------------------------ lidar
def test_vlp16_layout_and_determinism(boxwood_exact: Simulator) -> None:
    frame = boxwood_exact.lidar_frame(12)
    cloud = frame.cloud
    assert cloud.dtype == VLP16_DTYPE and cloud.dtype.itemsize == 25 and cloud.shape == (1800, 16)
    assert [cloud.dtype.fields[n][1] for n in ("x", "y", "z", "intensity", "ring", "time", "gt_label", "gt_instance")] == \
        [0, 4, 8, 12, 16, 18, 22, 23]
    np.testing.assert_array_equal(cloud["ring"][0], np.arange(16))
    assert np.all(np.diff(cloud["time"][:, 0]) > 0) and 0.09 < cloud["time"].max() < 0.1
    valid = np.isfinite(cloud["x"])
    assert 0.2 < valid.mean() < 0.95
    assert np.all(cloud["gt_label"][~valid] == NO_LABEL)
    assert np.all((cloud["intensity"][valid] >= 0) & (cloud["intensity"][valid] <= 255))
    again = Simulator(boxwood_exact.config).lidar_frame(12).cloud
    assert again.tobytes() == cloud.tobytes()
    flat_config = dataclasses.replace(boxwood_exact.config, vlp16=dataclasses.replace(boxwood_exact.config.vlp16, organized=False))
    flat = Simulator(flat_config, field=boxwood_exact.field).lidar_frame(12).cloud
    assert flat.ndim == 1 and flat.size == valid.sum() and np.isfinite(flat["x"]).all()


def test_vlp16_noise_dropouts_and_intensity_by_material() -> None:
    sim = Simulator(small_config("boxwood", seed=6))
    cloud = sim.lidar_frame(5).cloud
    valid = np.isfinite(cloud["x"])
    exact = Simulator(small_config("boxwood", seed=6, range_noise=0.0)).lidar_frame(5).cloud
    both = valid & np.isfinite(exact["x"])
    r = np.linalg.norm(np.stack([cloud[n][both] for n in "xyz"]), axis=0)
    r0 = np.linalg.norm(np.stack([exact[n][both] for n in "xyz"]), axis=0)
    assert 0.015 < np.std(r - r0) < 0.035
    assert (np.isfinite(exact["x"]) & ~valid).sum() > 50  # dropouts
    labels = cloud["gt_label"][valid]
    intensity = cloud["intensity"][valid]
    assert intensity[labels == CROP].mean() > intensity[labels == SOIL].mean() + 5


def test_crop_points_lie_on_their_boxwood(boxwood_exact: Simulator) -> None:
    sim = boxwood_exact
    instances = {int(i["id"]): i for i in sim.field.instances}
    total = 0
    for k in (8, 30, 55):
        pts, raw = world_points(sim, sim.lidar_frame(k))
        crop = raw["gt_label"] == CROP
        total += crop.sum()
        for p, ident in zip(pts[crop], raw["gt_instance"][crop]):
            plant = instances[int(ident)]
            assert plant["kind"] == KIND_CODES["boxwood"]
            assert np.hypot(p[0] - plant["x"], p[1] - plant["y"]) <= plant["radius"] * 1.1 + 0.006
            assert p[2] <= plant["top"] + 1e-3
        soil = (raw["gt_label"] == SOIL) & (raw["gt_instance"] == 0)
        ground = sim.field.sample_ground(pts[soil, 0], pts[soil, 1])
        inside = (pts[soil, 0] > sim.field.x0 + 0.05) & (pts[soil, 0] < sim.field.x_end - 0.05) & \
            (np.abs(pts[soil, 1]) < sim.field.config.width / 2 - 0.05)
        assert np.quantile(np.abs(pts[soil, 2] - ground)[inside], 0.95) < 0.01
    assert total > 200


def test_label_mask_agrees_with_projected_lidar(boxwood_exact: Simulator) -> None:
    sim = boxwood_exact
    agree = seen = 0
    for k in (10, 25, 40):
        cam = sim.camera_frame(k)
        lidar_index = int(round((sim.camera_times[k]) * sim.lidar_rate))
        pts, raw = world_points(sim, sim.lidar_frame(lidar_index))
        in_cam = (pts - cam.T_odom_camera[:3, 3]) @ cam.T_odom_camera[:3, :3]
        uv, valid = sim.camera.project(in_cam)
        u = np.round(uv[valid, 0]).astype(int).clip(0, sim.camera.width - 1)
        v = np.round(uv[valid, 1]).astype(int).clip(0, sim.camera.height - 1)
        dist = np.linalg.norm(in_cam[valid], axis=1)
        visible = np.abs(cam.image.depth[v, u] - dist) < 0.01  # not occluded
        seen += visible.sum()
        agree += (cam.image.label[v, u][visible] == raw["gt_label"][valid][visible]).sum()
    assert seen > 150
    assert agree / seen > 0.9


def test_linescan_ranges_match_points() -> None:
    sim = Simulator(small_config("sugarbeet", "linescan", seconds=2.0))
    frame = sim.lidar_frame(7)
    scan = frame.scan
    assert scan.ranges.shape == (361,) and sim.lidar.time_increment > 0
    finite = np.isfinite(scan.ranges)
    assert finite.mean() > 0.9
    norm = np.linalg.norm(np.stack([scan.points[n] for n in "xyz"], axis=1), axis=1)
    np.testing.assert_allclose(norm[finite], scan.ranges[finite], rtol=1e-5)
    assert np.all(scan.points["gt_label"][~finite] == NO_LABEL)
    np.testing.assert_allclose(scan.points["z"][finite], 0.0, atol=1e-6)  # the scan plane
    assert set(np.unique(scan.points["gt_label"][finite])) & {CROP, WEED}


# ------------------------------------------------------------------------------------------ camera
def test_camera_stamps_are_not_aligned_with_the_lidar(boxwood_exact: Simulator) -> None:
    sim = boxwood_exact
    offsets = sim.camera_times - np.round(sim.camera_times * sim.lidar_rate) / sim.lidar_rate
    assert np.all(np.abs(offsets) > 0.002)
    assert np.std(np.diff(sim.camera_times)) > 0.001


def test_images_depend_on_day_and_seed(sugarbeet: Simulator) -> None:
    base = sugarbeet.camera_frame(20).image.rgb.astype(float)
    assert np.array_equal(Simulator(sugarbeet.config, field=sugarbeet.field).camera_frame(20).image.rgb, base)
    config = sugarbeet.config
    other_day = dataclasses.replace(config, field=dataclasses.replace(config.field, day=config.field.day + 1))
    img_day = Simulator(other_day).camera_frame(20).image
    # Same plants (the camera stamp jitter differs per recording, so the view moves by a few mm).
    assert (img_day.label == sugarbeet.camera_frame(20).image.label).mean() > 0.98
    assert np.abs(img_day.rgb.astype(float).mean(axis=(0, 1)) - base.mean(axis=(0, 1))).max() > 3.0
    other_seed = dataclasses.replace(config, field=dataclasses.replace(config.field, seed=config.field.seed + 1))
    assert (Simulator(other_seed).camera_frame(20).image.label != sugarbeet.camera_frame(20).image.label).mean() > 0.05


def test_pixel_colours_overlap_but_separate_on_average(sugarbeet: Simulator) -> None:
    pixels = {c: [] for c in (SOIL, CROP, WEED)}
    for k in range(0, 60, 6):
        frame = sugarbeet.camera_frame(k).image
        rgb = frame.rgb.reshape(-1, 3).astype(float)
        label = frame.label.reshape(-1)
        for c in pixels:
            pixels[c].append(rgb[label == c])
    rgb = {c: np.concatenate(v) for c, v in pixels.items()}
    exg = {c: 2 * v[:, 1] - v[:, 0] - v[:, 2] for c, v in rgb.items()}
    # Soil vs vegetation: separable on average by excess green.
    assert exg[CROP].mean() > exg[SOIL].mean() + 2 * exg[SOIL].std()
    # Crop vs weed: distributions overlap (some weed greener than some crop, and the reverse).
    assert np.quantile(exg[WEED], 0.9) > np.quantile(exg[CROP], 0.5) > np.quantile(exg[WEED], 0.1)
    assert len(rgb[CROP]) > 500 and len(rgb[WEED]) > 500


def test_local_ground_plane_is_level_and_sees_the_pothole() -> None:
    field = generate_field(field_preset("boxwood", seed=2, length=6.0))
    a, b, c = field.local_ground_plane(1.5, 0.0, 0.8)
    assert abs(a) < 0.02 and abs(b) < 0.02 and abs(c) < 0.02
    px, py, radius = field.potholes[0]
    assert field.local_ground_plane(px, py, radius * 0.5)[0] < -0.5 * field.config.pothole_depth


def test_linescan_footprint_is_in_the_camera_image() -> None:
    sim = Simulator(small_config("boxwood", "linescan", seconds=2.0, range_noise=0.0))
    k = 10
    cam = sim.camera_frame(k)
    scan_index = int(round(sim.camera_times[k] * sim.lidar_rate))
    frame = sim.lidar_frame(scan_index)
    pts = frame.scan.points
    finite = np.isfinite(pts["x"])
    t = sim.lidar_time(scan_index) + pts["time"][finite].astype(np.float64)
    T = sim.true_poses(t) @ sim.T_base_lidar
    local = np.stack([pts[n][finite] for n in "xyz"], axis=1).astype(np.float64)
    world = np.einsum("nij,nj->ni", T[:, :3, :3], local) + T[:, :3, 3]
    uv, valid = sim.camera.project((world - cam.T_odom_camera[:3, 3]) @ cam.T_odom_camera[:3, :3])
    assert valid.mean() > 0.5
    u, v = np.round(uv[valid]).astype(int).T
    agree = cam.image.label[v.clip(0, sim.camera.height - 1), u.clip(0, sim.camera.width - 1)] == pts["gt_label"][finite][valid]
    assert agree.mean() > 0.85


def test_bad_input_raises_typed_errors(tmp_path) -> None:
    from weedseg_ros.errors import BagError, PointCloudFormatError
    from weedseg_ros.sim.recording import simulate_recording

    with pytest.raises(ConfigError):
        Simulator("boxwood")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        generate_field(small_config().robot)  # type: ignore[arg-type]
    with pytest.raises(PointCloudFormatError):
        HeightmapRaycaster(np.zeros(5, np.float32), 0.0, 0.0, 0.01)
    caster = HeightmapRaycaster(np.zeros((10, 10), np.float32), 0.0, 0.0, 0.01)
    with pytest.raises(PointCloudFormatError):
        caster.cast(np.zeros((3, 3)), np.zeros((2, 3)))
    # Rays that go up, or start non-finite, simply miss.
    hits = caster.cast(np.array([[0.05, 0.05, 1.0], [np.nan, 0.0, 1.0]]), np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]))
    assert not hits.hit.any()
    config = small_config(seconds=0.3)
    field = generate_field(config.field)
    with pytest.raises(ConfigError):
        Simulator(config, field=generate_field(dataclasses.replace(config.field, seed=99, length=4.0, width=1.0)))
    with pytest.raises(BagError):
        simulate_recording(config, tmp_path / "bad", storage="zip", progress=False, workers=1,
                           simulator=Simulator(config, field=field))


def test_the_documentation_pictures_of_the_simulation_are_drawn(tmp_path):
    from weedseg_ros.tools.sim_pictures import save_pictures

    paths = save_pictures(tmp_path, "boxwood")
    assert [p.name for p in paths] == ["sim_camera.png", "sim_lidar_topview.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
