"""core.plant_map without ROS: voxel fusion, point-id replacement, plants, ids, crop protection, memory, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.core.plant_map import PLANT_DTYPE, PlantMap, PlantMapConfig, plants_cloud, treatable_weeds
from weedseg_ros.errors import ConfigError, InputRejected, PointCloudFormatError

S = 1_000_000_000
T0 = 1_700_000_000 * S
VS = 0.01


def cloud(xyz, label, confidence=0.9, **extra) -> np.ndarray:
    xyz = np.atleast_2d(np.asarray(xyz, np.float64))
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1"), ("confidence", "<f4")]
    fields += [(name, np.asarray(values).dtype.str) for name, values in extra.items()]
    out = np.zeros(xyz.shape[0], fields)
    out["x"], out["y"], out["z"] = xyz.T
    out["label"], out["confidence"] = label, confidence
    for name, values in extra.items():
        out[name] = values
    return out


def disc(cx, cy, radius, z=0.02, step=VS) -> np.ndarray:
    """Points on a grid inside a disc (one per voxel column at ``step`` = the voxel size), at height z."""
    n = int(round(radius / step))
    g = np.arange(-n, n + 1) * step
    X, Y = np.meshgrid(g, g, indexing="ij")
    inside = X**2 + Y**2 <= radius**2 + 1e-12
    pts = np.column_stack([X[inside] + cx, Y[inside] + cy, np.full(int(inside.sum()), z)])
    return pts + step / 2  # voxel centres, away from the cell borders


def config(**changes) -> PlantMapConfig:
    base = dict(voxel_size=VS, link_distance=0.02, min_plant_voxels=3, min_target_confidence=0.5, update_period=0.0,
                confirm_updates=1)
    base.update(changes)
    return PlantMapConfig(**base)


# -- voxel fusion ---------------------------------------------------------------------------------------------
def test_voxel_seen_as_crop_three_times_and_weed_once_is_crop_with_its_confidence():
    m = PlantMap(config())
    for k, label in enumerate([CROP, WEED, CROP, CROP]):
        m.update(cloud([[0.105, 0.205, 0.005]], label, 0.8), T0 + k * S // 10)
    voxels = m.voxels()
    assert voxels.size == 1
    assert voxels["label"][0] == CROP
    assert voxels["confidence"][0] == pytest.approx(0.75)
    assert voxels["n_obs"][0] == 4
    assert (voxels["x"][0], voxels["y"][0], voxels["z"][0]) == pytest.approx((0.105, 0.205, 0.005), abs=1e-6)


def test_evidence_is_weighted_by_confidence_and_rgb_is_averaged():
    m = PlantMap(config())
    rgb = np.array([0x102030, 0x302010], np.uint32).view(np.float32)
    m.update(cloud([[0.005, 0.005, 0.005]] * 2, [CROP, WEED], [0.3, 0.9], rgb=rgb), T0)
    voxel = m.voxels()[0]
    assert voxel["label"] == WEED and voxel["confidence"] == pytest.approx(0.75)
    assert np.uint32(voxel["rgb"].view(np.uint32)) == 0x202020


def test_point_id_replaces_a_returns_contribution_without_it_every_cloud_counts():
    with_ids, without = PlantMap(config()), PlantMap(config())
    point = [[0.005, 0.005, 0.005]]
    for k in range(10):  # one return in ten consecutive clouds, crop nine times, weed in the newest
        label = WEED if k == 9 else CROP
        with_ids.update(cloud(point, label, 0.9, point_id=np.array([7], np.uint32), n_obs=np.array([k + 1], np.uint16)), T0 + k * S)
        without.update(cloud(point, label, 0.9), T0 + k * S)
    v = with_ids.voxels()[0]
    assert v["label"] == WEED and v["confidence"] == pytest.approx(1.0) and v["n_obs"] == 10  # its newest fused label
    w = without.voxels()[0]
    assert w["label"] == CROP and w["confidence"] == pytest.approx(0.9) and w["n_obs"] == 10
    # a return that left the buffer keeps its last contribution; a new id adds to it
    with_ids.update(cloud(point, CROP, 0.9, point_id=np.array([8], np.uint32), n_obs=np.array([1], np.uint16)), T0 + 20 * S)
    v = with_ids.voxels()[0]
    assert v["n_obs"] == 11 and v["confidence"] == pytest.approx(0.5)
    assert with_ids.n_records == 1


def test_unobserved_and_invisible_points_add_nothing():
    m = PlantMap(config())
    m.update(cloud([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]], CROP, n_obs=np.array([0, 2], np.uint16)), T0)
    assert m.voxels().size == 1 and m.voxels()["n_obs"][0] == 2
    m2 = PlantMap(config())
    m2.update(cloud([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]], CROP, visible=np.array([0, 1], np.uint8)), T0)
    assert m2.voxels().size == 1
    m3 = PlantMap(config())
    pts = [[np.nan, 0.0, 0.0], [0.1, 0.1, 0.0], [0.2, 0.2, 0.0]]
    m3.update(cloud(pts, [CROP, 255, UNKNOWN], [0.9, 0.9, 0.9]), T0)
    assert m3.voxels()["label"].tolist() == [UNKNOWN]


def test_a_point_id_that_becomes_unobserved_takes_its_contribution_back():
    m = PlantMap(config())
    p = [[0.005, 0.005, 0.005]]
    m.update(cloud(p, CROP, point_id=np.array([1], np.uint32), n_obs=np.array([1], np.uint16)), T0)
    m.update(cloud(p, CROP, point_id=np.array([1], np.uint32), n_obs=np.array([0], np.uint16)), T0 + S)
    assert m.voxels().size == 0


# -- plants -----------------------------------------------------------------------------------------------------
def test_clustering_separates_plants_and_measures_them():
    m = PlantMap(config())
    crop = disc(0.0, 0.0, 0.08, z=0.10)
    weed = disc(0.30, 0.0, 0.02, z=0.03)
    soil = disc(0.15, 0.0, 0.04, z=0.0)
    stem = np.array([[0.005, 0.005, 0.005]])  # the crop's lowest voxel
    pts = np.vstack([crop, weed, soil, stem])
    labels = np.r_[np.full(len(crop), CROP), np.full(len(weed), WEED), np.full(len(soil), SOIL), CROP]
    plants = m.update(cloud(pts, labels), T0)
    assert plants.size == 2
    c, w = plants[plants["label"] == CROP][0], plants[plants["label"] == WEED][0]
    assert (c["x"], c["y"]) == pytest.approx((0.005, 0.005), abs=0.003)
    assert c["radius"] == pytest.approx(0.085, abs=0.011)
    assert c["height"] == pytest.approx(0.11, abs=0.011) and c["z"] == pytest.approx(0.0, abs=1e-9)
    assert c["n_points"] == len(crop) + 1 and c["confidence"] == pytest.approx(1.0)
    assert (w["x"], w["y"]) == pytest.approx((0.305, 0.005), abs=0.003)
    assert w["radius"] == pytest.approx(0.025, abs=0.011)
    assert c["first_seen"] == T0 and c["last_seen"] == T0


def returns_in_disc(cx, cy, radius, n, rng, z=0.01) -> np.ndarray:
    """``n`` returns spread uniformly over a disc (a small weed seen from above)."""
    r, a = radius * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full(n, z)])


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.006, 0.011), (0.0131, 0.0042)])
def test_a_small_weed_is_measured_from_its_returns_not_from_the_voxel_grid(offset):
    """A 1.7 cm weed at 1.5 cm voxels, anywhere on the grid, with a few returns scattered 2.5-4.5 cm behind it
    (range noise): its centre within 1 mm, its radius within 3 mm (the farthest column gave 3-4 cm)."""
    rng = np.random.default_rng(7)
    cx, cy = 0.30 + offset[0], 0.20 + offset[1]
    weed = returns_in_disc(cx, cy, 0.017, 400, rng)
    scattered = np.array([[cx - d, cy, 0.01] for d in (0.025, 0.035, 0.045)])
    m = PlantMap(config(voxel_size=0.015, link_distance=0.03))
    plants = m.update(cloud(np.vstack([weed, scattered]), WEED), T0)
    assert plants.size == 1
    w = plants[0]
    assert np.hypot(w["x"] - cx, w["y"] - cy) <= 0.001
    assert w["radius"] == pytest.approx(0.017, abs=0.003)
    assert w["n_points"] == 403
    clean = PlantMap(config(voxel_size=0.015, link_distance=0.03)).update(cloud(weed, WEED), T0)[0]
    assert clean["radius"] == pytest.approx(0.017, abs=0.001)


def test_a_crop_plants_radius_covers_all_of_it():
    """A crop plant protects its whole extent: a rosette's few returns at its leaf tips count in full."""
    rng = np.random.default_rng(3)
    core = returns_in_disc(0.0, 0.0, 0.06, 2000, rng)
    tips = np.array([[0.0, 0.12, 0.01], [-0.12, 0.0, 0.01], [0.09, -0.08, 0.01]])  # sparse leaf tips
    arms = np.vstack([np.linspace([0, 0.05, 0.01], t, 30) for t in tips])  # thin leaves out to the tips
    plants = PlantMap(config(voxel_size=0.015, link_distance=0.03)).update(cloud(np.vstack([core, arms, tips]), CROP), T0)
    assert plants.size == 1 and plants["label"][0] == CROP
    c = plants[0]
    reach = np.hypot(tips[:, 0] - c["x"], tips[:, 1] - c["y"]).max()
    assert reach <= c["radius"] <= reach + 0.015


def test_a_crop_plant_seen_densely_on_its_near_side_keeps_its_disc():
    """A 10 cm crop plant whose near third holds ten times the returns of the rest (the faces the sensors see
    best): its protected disc is the smallest one around it, not one around the returns' mean."""
    rng = np.random.default_rng(5)
    crop = returns_in_disc(1.0, 0.5, 0.10, 3000, rng)
    near = crop[crop[:, 0] < 1.0 - 0.033]
    pts = np.vstack([crop] + [near] * 9)
    c = PlantMap(config(voxel_size=0.015, link_distance=0.03)).update(cloud(pts, CROP), T0)[0]
    assert np.hypot(c["x"] - 1.0, c["y"] - 0.5) <= 0.01
    assert 0.10 <= c["radius"] <= 0.10 + 0.015


def test_a_weed_touching_a_crop_plant_does_not_widen_its_protected_disc():
    """A weed growing against a crop plant is part of it (never a target), but the crop's disc is the disc of
    the crop alone: it does not reach out over the weed towards the weeds around it."""
    rng = np.random.default_rng(11)
    crop = returns_in_disc(0.0, 0.0, 0.10, 3000, rng, z=0.10)
    touching = returns_in_disc(0.125, 0.0, 0.025, 200, rng, z=0.03)
    pts = np.vstack([crop, touching])
    labels = np.r_[np.full(len(crop), CROP), np.full(len(touching), WEED)]
    cfg = config(voxel_size=0.015, link_distance=0.03)
    plants = PlantMap(cfg).update(cloud(pts, labels), T0)
    assert plants.size == 1 and plants["label"][0] == CROP and plants["treatable"][0] == 0
    alone = PlantMap(cfg).update(cloud(crop, CROP), T0)[0]
    c = plants[0]
    assert (c["x"], c["y"], c["radius"]) == pytest.approx((alone["x"], alone["y"], alone["radius"]), abs=1e-6)
    assert c["radius"] <= 0.10 + 0.015 and c["n_points"] == len(pts)


def test_a_weeds_stem_is_the_centre_of_its_lower_half():
    """Returns that range noise pulls towards a forward-looking sensor along its tilted rays are also pulled up
    (on the simulated drives the top quarter of a rosette's returns sits 3 cm nearer the sensor, the bottom one
    on the true centre): a weed whose upper returns lie 3 cm towards the sensor has its stem at the centre of its
    lower half, not at the mean of all its returns.  A flat weed (one voxel layer) keeps the mean of all."""
    rng = np.random.default_rng(2)
    cx, cy = 0.40, 0.10
    lower = returns_in_disc(cx, cy, 0.03, 600, rng, z=0.01)
    upper = returns_in_disc(cx - 0.03, cy, 0.03, 600, rng, z=0.05)
    pts = np.vstack([lower, upper])
    cfg = config(voxel_size=0.015, link_distance=0.03)
    w = PlantMap(cfg).update(cloud(pts, WEED), T0)[0]
    assert (w["x"], w["y"]) == pytest.approx((lower[:, 0].mean(), lower[:, 1].mean()), abs=1e-6)
    assert np.hypot(w["x"] - cx, w["y"] - cy) <= 0.003
    assert w["n_points"] == len(pts) and w["radius"] >= 0.03  # the extent is all of it
    everything = PlantMap(config(voxel_size=0.015, link_distance=0.03, stem_height_fraction=1.0)).update(cloud(pts, WEED), T0)[0]
    assert everything["x"] == pytest.approx(pts[:, 0].mean(), abs=1e-6)
    flat = returns_in_disc(cx, cy, 0.03, 500, rng, z=0.005)
    f = PlantMap(cfg).update(cloud(flat, WEED), T0)[0]
    assert (f["x"], f["y"]) == pytest.approx((flat[:, 0].mean(), flat[:, 1].mean()), abs=1e-6)


def test_a_plants_position_follows_its_newest_returns():
    """Returns weigh half as much per position_half_life since they were last in a cloud: returns A sent again
    in every cloud keep their full weight, returns B that left the buffer two half-lives ago weigh a quarter, and
    returns C that came last weigh fully.  Half-life 0 weighs all alike."""
    rng = np.random.default_rng(4)
    a = returns_in_disc(0.30, 0.0, 0.02, 300, rng)
    b = returns_in_disc(0.33, 0.0, 0.02, 300, rng)
    c = returns_in_disc(0.32, 0.0, 0.02, 300, rng)
    ids_a, ids_b, ids_c = (np.arange(k * 300, (k + 1) * 300, dtype=np.uint32) for k in range(3))

    def run(half_life):
        m = PlantMap(config(voxel_size=0.015, link_distance=0.03, position_half_life=half_life))
        m.update(cloud(np.vstack([a, b]), WEED, point_id=np.r_[ids_a, ids_b]), T0)
        m.update(cloud(a, WEED, point_id=ids_a), T0 + S // 2)
        return m.update(cloud(np.vstack([a, c]), WEED, point_id=np.r_[ids_a, ids_c]), T0 + S)[0]

    w = run(0.5)
    expected = (a[:, 0].sum() + b[:, 0].sum() / 4 + c[:, 0].sum()) / (300 + 300 / 4 + 300)
    assert w["x"] == pytest.approx(expected, abs=1e-9)
    assert w["n_points"] == 900
    assert run(0.0)["x"] == pytest.approx(np.vstack([a, b, c])[:, 0].mean(), abs=1e-9)


def test_long_unseen_returns_keep_their_position():
    """Weights of returns unseen for hundreds of half-lives (2^-500: below a float's range once squared) are held
    at a floor, each voxel with its own mean position: the plant keeps its place (its voxels then weigh alike)."""
    rng = np.random.default_rng(6)
    weed = returns_in_disc(0.50, 0.20, 0.02, 200, rng)
    m = PlantMap(config(voxel_size=0.015, link_distance=0.03, position_half_life=0.1, forget_after=86400.0))
    m.update(cloud(weed, WEED), T0)
    far = returns_in_disc(1.50, 0.20, 0.02, 200, rng)
    plants = m.update(cloud(far, WEED), T0 + 50 * S)
    old = plants[np.argmin(np.abs(plants["x"] - 0.5))]
    assert plants.size == 2 and np.isfinite(plants["x"]).all()
    assert np.hypot(old["x"] - weed[:, 0].mean(), old["y"] - weed[:, 1].mean()) <= 0.015 / 2


def test_a_plant_is_voted_as_a_whole_and_small_specks_are_no_plants():
    m = PlantMap(config(min_plant_voxels=4))
    bush = disc(0.0, 0.0, 0.05)
    labels = np.full(len(bush), CROP)
    labels[:5] = WEED  # weed-looking foliage on the crop plant
    speck = np.array([[0.5, 0.5, 0.0], [0.51, 0.5, 0.0]]) + 0.005
    plants = m.update(cloud(np.vstack([bush, speck]), np.r_[labels, WEED, WEED]), T0)
    assert plants.size == 1 and plants["label"][0] == CROP
    assert plants["confidence"][0] == pytest.approx(1 - 5 / len(bush), abs=1e-6)
    assert plants["treatable"][0] == 0


def test_link_distance_bridges_a_one_voxel_gap():
    row = np.array([[x, 0.005, 0.005] for x in (0.005, 0.015, 0.035, 0.045)])  # gap at x=0.025
    assert m_plants(row, link_distance=0.02).size == 1
    assert m_plants(row, link_distance=0.01, min_plant_voxels=2).size == 2


def m_plants(points, **changes):
    return PlantMap(config(**changes)).update(cloud(points, CROP), T0)


# -- crop protection --------------------------------------------------------------------------------------------
def plant_rows(*rows):
    out = np.zeros(len(rows), PLANT_DTYPE)
    for i, (ident, label, x, y, radius, conf) in enumerate(rows):
        out[i]["id"], out[i]["label"], out[i]["x"], out[i]["y"] = ident, label, x, y
        out[i]["radius"], out[i]["confidence"] = radius, conf
    return out


@pytest.mark.parametrize(("offset", "treatable"), [(0.01, 1), (-0.01, 0)])
def test_protection_rule_by_construction(offset, treatable):
    protect, crop_r, weed_r = 0.05, 0.10, 0.02
    x = crop_r + protect + weed_r + offset  # weed centre 1 cm outside / inside the protected zone
    plants = plant_rows((1, CROP, 0.0, 0.0, crop_r, 1.0), (2, WEED, x, 0.0, weed_r, 0.9), (3, WEED, -2.0, 0.0, weed_r, 0.9))
    out = treatable_weeds(plants, protect, 0.5)
    assert out["treatable"].tolist() == [0, treatable, 1]
    assert out["distance_to_crop"][1] == pytest.approx(x - crop_r, abs=1e-6)
    assert out["distance_to_crop"][0] == np.inf  # the only crop plant is itself
    assert treatable_weeds(plants, protect, 0.95)["treatable"].tolist() == [0, 0, 0]  # too unsure to strike


@pytest.mark.parametrize(("offset", "treatable"), [(0.01, 1), (-0.01, 0)])
def test_protection_rule_on_mapped_plants(offset, treatable):
    protect = 0.05
    crop = disc(0.0, 0.0, 0.06)
    c = PlantMap(config()).update(cloud(crop, CROP), T0)[0]
    probe = disc(0.0, 0.0, 0.015)
    w0 = PlantMap(config()).update(cloud(probe, WEED), T0)[0]
    target = c["x"] + c["radius"] + protect + w0["radius"] + offset  # weed centre 1 cm outside / inside
    weed = probe + [np.round((target - w0["x"]) / VS) * VS, 0.0, 0.0]  # moved by whole voxels
    plants = PlantMap(config(crop_protection_radius=protect)).update(
        cloud(np.vstack([crop, weed]), np.r_[np.full(len(crop), CROP), np.full(len(weed), WEED)]), T0)
    w = plants[plants["label"] == WEED][0]
    margin = float(w["distance_to_crop"]) - (protect + float(w["radius"]))
    assert abs(margin - offset) <= VS / 2 + 1e-6
    assert w["treatable"] == treatable


# -- ids -------------------------------------------------------------------------------------------------------
def field_view(centres, x_from, x_to):
    """The plants' voxels the robot sees in a window [x_from, x_to) along x."""
    pts = np.vstack([disc(cx, cy, r) for cx, cy, r, _ in centres])
    labels = np.concatenate([np.full(len(disc(cx, cy, r)), lab) for cx, cy, r, lab in centres])
    inside = (pts[:, 0] >= x_from) & (pts[:, 0] < x_to)
    return cloud(pts[inside], labels[inside])


def test_ids_are_stable_while_the_robot_drives_over_the_plants():
    centres = [(0.2, 0.0, 0.05, CROP), (0.45, 0.2, 0.03, WEED), (0.7, -0.1, 0.06, CROP), (1.0, 0.1, 0.02, WEED)]
    m = PlantMap(config(window_radius=0.8))
    ids: dict[int, set[int]] = {}
    for k in range(30):  # a 0.6 m camera window moving 4 cm per cloud
        front = 0.04 * k
        plants = m.update(field_view(centres, front - 0.6, front), T0 + k * S // 10)
        for p in plants:
            true = int(np.argmin([np.hypot(p["x"] - cx, p["y"] - cy) for cx, cy, _, _ in centres]))
            ids.setdefault(true, set()).add(int(p["id"]))
    assert sorted(ids) == [0, 1, 2, 3]
    # a plant seen first in part keeps its id while more of it comes into view and its centre moves
    assert all(len(v) == 1 for v in ids.values()), ids
    assert len(set().union(*ids.values())) == 4


def test_a_large_plant_keeps_its_id_while_its_centre_moves_more_than_the_association_distance():
    # a 15 cm crop plant comes into view 12 cm per update: its centre moves ~6 cm > association_distance (5 cm)
    m = PlantMap(config(window_radius=2.0, association_distance=0.05))
    ids = set()
    for k in range(1, 5):
        plants = m.update(field_view([(0.5, 0.0, 0.15, CROP)], 0.0, 0.35 + 0.12 * k), T0 + k * S // 10)
        assert plants.size == 1
        ids.add(int(plants["id"][0]))
    assert len(ids) == 1


def test_a_plant_is_reported_once_confirmed_and_fragments_seen_once_never_are():
    m = PlantMap(config(confirm_updates=3))
    crop, weed, speck = disc(0, 0, 0.04), disc(0.3, 0, 0.02), disc(0.6, 0.3, 0.02)
    scene = [cloud(np.vstack([crop, weed]), np.r_[np.full(len(crop), CROP), np.full(len(weed), WEED)]),
             cloud(np.vstack([crop, weed, speck]), np.r_[np.full(len(crop), CROP), np.full(len(weed) + len(speck), WEED)])]
    assert m.update(scene[0], T0).size == 0  # found once
    assert m.update(scene[1], T0 + S // 10).size == 0  # twice (and the speck once)
    m.update(cloud(disc(0.6, 0.3, 0.02), SOIL), T0 + S // 5 - 1)  # the speck's voxels become soil: it is gone
    third = m.update(scene[0], T0 + S // 5 + S // 10)
    assert sorted(third["label"].tolist()) == [CROP, WEED]  # the third time: both reported, the speck never
    assert (third["first_seen"] == T0).all() and third["id"].tolist() == [1, 2]
    # an unconfirmed crop plant protects already: a new crop next to the confirmed weed makes it no target
    assert third["treatable"][third["label"] == WEED][0] == 1
    near = disc(0.3, 0.09, 0.03)
    later = m.update(cloud(np.vstack([crop, weed, near]), np.r_[np.full(len(crop), CROP), np.full(len(weed), WEED),
                                                                 np.full(len(near), CROP)]), T0 + S)
    assert CROP in later["label"] and later.size == 2 and later["treatable"][later["label"] == WEED][0] == 0


def test_a_plant_that_vanishes_longer_than_the_timeout_comes_back_with_a_new_id():
    m = PlantMap(config(track_timeout=1.0, forget_after=0.5))
    first = m.update(cloud(disc(0, 0, 0.03), CROP), T0)
    m.update(cloud(disc(2, 0, 0.03), SOIL), T0 + S)  # the plant's voxels are forgotten
    assert m.plants.size == 0
    again = m.update(cloud(disc(0, 0, 0.03), CROP), T0 + 3 * S)
    assert again["id"][0] > first["id"][0]


# -- memory -----------------------------------------------------------------------------------------------------
def test_memory_is_bounded_by_the_window_the_age_and_max_voxels():
    m = PlantMap(config(window_radius=0.5, min_plant_voxels=1))
    sizes = []
    for k in range(60):  # 6 m of field, 10 cm per cloud, 600 voxels per cloud
        g = np.arange(0.0, 0.1, VS) + 0.1 * k
        X, Y = np.meshgrid(g, np.arange(-0.3, 0.3, 0.01), indexing="ij")
        pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)]) + 0.005
        ids = np.arange(k * X.size, (k + 1) * X.size, dtype=np.uint32)
        m.update(cloud(pts, CROP, point_id=ids, n_obs=np.ones(X.size, np.uint16)), T0 + k * S // 10)
        sizes.append(m.n_voxels)
        assert m.n_records == X.size
    assert max(sizes[20:]) <= 1.01 * min(sizes[20:]) and max(sizes) < 0.2 * 60 * 600  # steady: the window only
    vox = m.voxels()
    assert np.hypot(vox["x"] - 5.95, vox["y"]).max() <= 0.5 + VS
    capped = PlantMap(config(max_voxels=500))
    capped.update(cloud(disc(0, 0, 0.2), CROP), T0)
    capped.update(cloud(disc(1, 0, 0.05), WEED), T0 + S)
    assert capped.n_voxels == 500 and (capped.voxels()["label"] == WEED).sum() == len(disc(1, 0, 0.05))
    aged = PlantMap(config(forget_after=1.0))
    aged.update(cloud(disc(0, 0, 0.05), CROP), T0)
    aged.update(cloud(disc(0.2, 0, 0.05), CROP), T0 + 2 * S)
    assert aged.n_voxels == len(disc(0.2, 0, 0.05))


# -- bad input ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [
    np.zeros(3, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("confidence", "<f4")]),  # no label
    np.zeros(3, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1")]),  # no confidence
    np.zeros(3, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "<f4"), ("confidence", "<f4")]),  # float label
    np.zeros(3, [("x", "<f4"), ("y", "<f4"), ("label", "u1"), ("confidence", "<f4")]),  # no z
    cloud([[0, 0, 0], [1, 1, 1]], CROP, point_id=np.array([3, 3], np.uint32)),  # repeated ids
    np.zeros((3, 4), np.float32),  # not a structured array
])
def test_malformed_clouds_raise_typed_errors_and_leave_the_map_unchanged(bad):
    m = PlantMap(config())
    m.update(cloud(disc(0, 0, 0.03), CROP), T0)
    before = m.voxels()
    with pytest.raises(PointCloudFormatError):
        m.update(bad, T0 + S)
    assert np.array_equal(m.voxels(), before) and m.newest_ns == T0


def test_stamps_out_of_order_are_refused_and_a_clock_jump_restarts_the_map():
    warnings = []
    m = PlantMap(config(), on_warning=lambda reason, text: warnings.append(reason))
    m.update(cloud(disc(0, 0, 0.03), CROP), T0 + 10 * S)
    with pytest.raises(InputRejected) as err:
        m.update(cloud(disc(0, 0, 0.03), CROP), T0 + 10 * S)
    assert err.value.reason == "out_of_order"
    first_id = int(m.plants["id"][0])
    far = cloud([[1e6, 0, 0]], CROP)
    with pytest.raises(InputRejected, match="cannot be mapped"):
        PlantMap(config(voxel_size=0.005, link_distance=0.005)).update(far, T0)
    m.update(cloud(disc(0, 0, 0.03), WEED), T0)  # 10 s back: a bag loop
    assert warnings == ["clock_jump"] and (m.voxels()["label"] == WEED).all()
    assert m.plants["id"][0] > first_id  # ids are never reused


def test_a_clock_jump_ahead_restarts_the_map_as_one_back_does():
    warnings = []
    m = PlantMap(config(), on_warning=lambda reason, text: warnings.append(reason))
    m.update(cloud(disc(0, 0, 0.03), CROP), T0)
    m.update(cloud(disc(0, 0, 0.03), WEED), T0 + 61 * S)  # a stream switched to another clock
    assert warnings == ["clock_jump"] and (m.voxels()["label"] == WEED).all()
    assert m.newest_ns == T0 + 61 * S


def test_config_is_validated():
    with pytest.raises(ConfigError):
        PlantMapConfig(voxel_size=0.0)
    with pytest.raises(ConfigError):
        PlantMapConfig(voxel_size=0.02, link_distance=0.01)


def test_plants_cloud_has_the_published_fields_in_seconds():
    m = PlantMap(config())
    m.update(cloud(disc(0, 0, 0.03), CROP), T0)
    rows = plants_cloud(m.plants)
    assert rows.dtype.names == ("x", "y", "z", "radius", "height", "label", "confidence", "id", "n_points",
                                "first_seen", "last_seen", "treatable", "distance_to_crop")
    assert rows["first_seen"][0] == pytest.approx(T0 / 1e9)


def test_clouds_within_the_update_period_are_passed_over() -> None:
    """Each classified cloud carries every point's newest label: the map uses one every update_period."""
    m = PlantMap(config(update_period=0.2))
    used = []
    for k in range(10):  # 10 Hz for 1 s: the clouds of 0, 0.2, 0.4, 0.6 and 0.8 s are used
        m.update(cloud([[0.105, 0.205, 0.005]], CROP, 0.8), T0 + k * S // 10)
        used.append(m.updated)
    assert used == [True, False] * 5
    assert m.voxels()["n_obs"][0] == 5
    with pytest.raises(InputRejected):  # an older stamp is still refused, not passed over
        m.update(cloud([[0.105, 0.205, 0.005]], CROP, 0.8), T0)


# -- crop-row prior ----------------------------------------------------------------------------------------------
ROW_Y = (0.0, 0.5)


def row_field(extra=()):
    """Crop plants every 0.2 m on rows y = 0 and 0.5 (alternately 2 cm off their line) plus ``extra`` plants."""
    plants = [(x, y + (0.02 if k % 2 else -0.02), 0.04, CROP) for y in ROW_Y for k, x in enumerate(np.arange(0.1, 2.0, 0.2))]
    return plants + list(extra)


def drive(m, centres, steps=40, heading=0.0, step=0.05, window=0.6, start=0.0):
    """Drive along ``heading`` (radians from x) ``step`` per cloud; every cloud holds the plants' voxels within
    ``window`` behind the front and a soil strip across the field (so the map's centre follows the robot)."""
    c, s = np.cos(heading), np.sin(heading)
    pts = np.vstack([disc(cx, cy, r) for cx, cy, r, _ in centres])
    labels = np.concatenate([np.full(len(disc(cx, cy, r)), lab) for cx, cy, r, lab in centres])
    g = np.arange(-0.6, 1.1, 0.05)
    plants = None
    for k in range(steps):
        front = start + step * k
        along = pts[:, :2] @ [c, s]
        inside = (along >= front - window) & (along < front)
        soil_along = np.arange(front - window, front, 0.05)
        A, G = np.meshgrid(soil_along, g, indexing="ij")
        soil = np.column_stack([A.ravel() * c - G.ravel() * s, A.ravel() * s + G.ravel() * c, np.full(A.size, -0.05)])
        xyz = np.vstack([pts[inside], soil])
        lab = np.r_[labels[inside], np.full(len(soil), SOIL)]
        plants = m.update(cloud(xyz, lab), T0 + k * S // 10)
    return plants


def nearest(plants, x, y):
    return plants[int(np.argmin(np.hypot(plants["x"] - x, plants["y"] - y)))]


def test_row_prior_makes_an_off_row_crop_plant_a_weed_and_keeps_on_row_ones():
    off, on = (1.0, 0.25, 0.03, CROP), (1.2, 0.56, 0.03, CROP)  # 25 cm off both rows / 6 cm off row 0.5
    wide = (1.6, 0.61, 0.05, CROP)  # centre 11 cm off row 0.5, its disc 6 cm: on the row
    m = PlantMap(config(row_prior="auto", window_radius=3.0, row_tolerance=0.08))
    plants = drive(m, row_field([off, on, wide]))
    assert m.rows is not None
    assert m.rows.offsets == pytest.approx(list(ROW_Y), abs=0.03)  # the plants off their line pull a little
    assert abs(m.rows.direction[0]) == pytest.approx(1.0, abs=1e-3)
    moved = nearest(plants, 1.0, 0.25)
    assert moved["label"] == WEED and moved["treatable"] == 1
    assert moved["confidence"] == pytest.approx(1.0)  # its confidence is kept
    assert nearest(plants, 1.2, 0.56)["label"] == CROP
    assert nearest(plants, 1.6, 0.62)["label"] == CROP
    assert (plants["label"] == CROP).sum() == 2 * 10 + 2


def test_row_prior_follows_a_field_not_aligned_with_odom():
    heading = np.deg2rad(30.0)
    rot = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
    field = [(*(rot @ [x, y]), r, lab) for x, y, r, lab in row_field([(1.0, 0.25, 0.03, CROP)])]
    m = PlantMap(config(row_prior="auto", window_radius=3.0))
    plants = drive(m, field, heading=heading)
    assert abs(m.rows.direction @ rot[:, 0]) == pytest.approx(1.0, abs=1e-3)
    assert nearest(plants, *(rot @ [1.0, 0.25]))["label"] == WEED
    assert (plants["label"] == CROP).sum() == 2 * 10


def test_row_prior_changes_nothing_before_the_rows_are_known_or_when_off():
    field = row_field([(1.0, 0.25, 0.03, CROP)])
    standing = PlantMap(config(row_prior="auto", window_radius=3.0))
    plants = drive(standing, field, steps=3, step=0.0, window=3.0, start=2.5)  # all in view, the robot stands
    assert standing.rows is None
    assert (plants["label"] == CROP).all() and plants.size == 21
    off = PlantMap(config(window_radius=3.0))  # the default: off
    plants = drive(off, field)
    assert off.rows is None and (plants["label"] == CROP).all()
    few = PlantMap(config(row_prior="auto", window_radius=3.0, row_min_voxels=100_000))  # too few crop voxels: rows unknown
    plants = drive(few, field)
    assert few.rows is None and (plants["label"] == CROP).all()
    short = PlantMap(config(row_prior="auto", window_radius=3.0, row_min_length=10.0))  # no line is long enough: no row
    plants = drive(short, field)
    assert short.rows is not None and short.rows.offsets.size == 0 and (plants["label"] == CROP).all()


def test_row_prior_with_one_row_no_crop_and_a_curved_path_does_not_crash():
    one_row = [p for p in row_field([(1.0, 0.25, 0.03, CROP)]) if p[1] < 0.4]
    m = PlantMap(config(row_prior="auto", window_radius=3.0))
    plants = drive(m, one_row)
    assert m.rows.offsets == pytest.approx([0.0], abs=0.02)
    assert nearest(plants, 1.0, 0.25)["label"] == WEED
    weeds_only = [(x, y, r, WEED) for x, y, r, _ in row_field()]
    m = PlantMap(config(row_prior="auto", window_radius=3.0))
    plants = drive(m, weeds_only)
    assert m.rows is None and (plants["label"] == WEED).all() and plants.size == 20
    m = PlantMap(config(row_prior="auto", window_radius=3.0))
    for k in range(60):  # a circle of radius 0.5 m: the direction turns all the time
        a = k * 0.1
        pts = disc(0.5 * np.cos(a), 0.5 * np.sin(a), 0.04)
        m.update(cloud(pts, CROP), T0 + k * S // 10)
    assert m.plants.size >= 1 and np.isfinite(m.plants["x"]).all()
    empty = PlantMap(config(row_prior="auto"))
    assert empty.update(cloud(np.zeros((0, 3)), CROP), T0).size == 0 and empty.rows is None


def test_row_helpers_on_degenerate_input():
    from weedseg_ros.core.crop_rows import CropRows, apply_row_prior, driving_direction, row_direction, row_lines
    assert driving_direction(np.zeros((0, 2)), 0.5) is None
    assert driving_direction(np.array([[0.0, 0.0], [0.0, 0.0]]), 0.5) is None
    x = np.array([1.0, 0.0])
    assert row_direction(np.zeros((0, 2)), np.zeros(0), x, 0.08, 0.3) == pytest.approx(x)
    assert row_direction(np.full((30, 2), 0.3), np.ones(30), x, 0.08, 0.3) == pytest.approx(x)  # none better: no turn
    assert row_lines(np.zeros(0, PLANT_DTYPE), x, 0.08, 0.05, 0.4).offsets.size == 0
    plants = plant_rows((1, CROP, 0.0, 0.3, 0.02, 0.9), (2, CROP, 0.1, 0.3, 0.02, 0.9), (3, CROP, 0.2, np.nan, 0.02, 0.9))
    assert row_lines(plants, x, 0.08, 0.05, 0.4).offsets.size == 0  # no returns, too short
    plants["n_points"] = 10
    assert row_lines(plants, x, 0.08, 0.05, 0.1).offsets == pytest.approx([0.3])
    one = plant_rows((1, CROP, 0.0, 0.3, 0.02, 0.9))
    assert apply_row_prior(one, CropRows(x, np.zeros(0)), 0.08, 0.3)["label"].tolist() == [CROP]
    assert apply_row_prior(one, None, 0.08, 0.3)["label"].tolist() == [CROP]
    assert apply_row_prior(one, CropRows(x, np.array([0.0])), 0.08, 0.3)["label"].tolist() == [WEED]
    assert apply_row_prior(one, CropRows(x, np.array([0.0])), 0.08, 0.2)["label"].tolist() == [CROP]  # beyond: unseen row?
    with pytest.raises(ConfigError):
        PlantMapConfig(row_prior="sometimes")


def test_a_plant_judged_off_row_stays_a_weed_once_the_robot_is_past_row_radius():
    field = row_field([(0.3, 0.25, 0.03, CROP)])
    m = PlantMap(config(row_prior="auto", window_radius=5.0, row_radius=1.0, track_timeout=100.0))
    plants = drive(m, field, steps=30)  # front at 1.45 m: the off-row plant within 1 m of the centre
    assert nearest(plants, 0.3, 0.25)["label"] == WEED
    ident = int(nearest(plants, 0.3, 0.25)["id"])
    pts = disc(0.3, 0.25, 0.03)
    later = None
    for k in range(30, 60):  # the robot drives on over soil; the plant is still seen (a rear view) out of row_radius
        A, G = np.meshgrid(np.arange(0.05 * k - 0.6, 0.05 * k, 0.05), np.arange(-0.6, 1.1, 0.05), indexing="ij")
        soil = np.column_stack([A.ravel(), G.ravel(), np.full(A.size, -0.05)])
        later = m.update(cloud(np.vstack([pts, soil]), np.r_[np.full(len(pts), CROP), np.full(len(soil), SOIL)]),
                         T0 + k * S // 10)
    p = later[later["id"] == ident]
    assert p.size == 1 and p["label"][0] == WEED
    assert np.hypot(p["x"][0] - m._path[-1, 0], p["y"][0] - m._path[-1, 1]) > 1.0
