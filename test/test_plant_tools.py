"""export-map writers and the plant-level score, on synthetic maps and a synthetic truth (no recording)."""

from __future__ import annotations

import numpy as np
import pytest

from test_plant_map import cloud, disc
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.core.plant_map import PLANT_DTYPE, PlantMap, PlantMapConfig
from weedseg_ros.sim.field import INSTANCE_DTYPE
from weedseg_ros.tools.export_map import write_pcd, write_ply
from weedseg_ros.tools.plots import plot_map
from weedseg_ros.tools.plants import (MISS_REASONS, MappedDrive, SimulatedTruth, missed_key, missed_summary, plant_table,
                                    score_plants)

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000


def mapped():
    m = PlantMap(PlantMapConfig(voxel_size=0.01, link_distance=0.02, confirm_updates=1))
    pts = np.vstack([disc(0, 0, 0.06), disc(0.4, 0, 0.02), disc(0.2, 0.2, 0.03)])
    labels = np.r_[np.full(len(disc(0, 0, 0.06)), CROP), np.full(len(disc(0.4, 0, 0.02)), WEED), np.full(len(disc(0.2, 0.2, 0.03)), SOIL)]
    m.update(cloud(pts, labels), T0)
    return m


def test_ply_and_pcd_hold_every_voxel_in_class_colours(tmp_path):
    m = mapped()
    voxels = m.voxels()
    ply = write_ply(tmp_path / "map.ply", voxels).read_bytes()
    head, body = ply.split(b"end_header\n")
    assert f"element vertex {voxels.size}".encode() in head
    rows = np.frombuffer(body, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                                ("label", "u1"), ("confidence", "<f4"), ("n_obs", "<u4")])
    assert rows.size == voxels.size and np.array_equal(rows["label"], voxels["label"])
    assert (rows["red"][rows["label"] == WEED] == 255).all() and (rows["green"][rows["label"] == CROP] == 200).all()
    pcd = write_pcd(tmp_path / "map.pcd", voxels).read_bytes()
    head, body = pcd.split(b"DATA binary\n")
    assert f"POINTS {voxels.size}".encode() in head
    assert len(body) == voxels.size * (4 * 4 + 1 + 4 + 4)
    picture = plot_map(tmp_path / "top.png", voxels, m.plants, 0.05)
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def truth_table(rows):
    out = np.zeros(len(rows), INSTANCE_DTYPE)
    for i, (ident, label, x, y, r) in enumerate(rows):
        out[i]["id"], out[i]["label"], out[i]["x"], out[i]["y"], out[i]["radius"] = ident, label, x, y, r
    return out


def plants(rows):
    out = np.zeros(len(rows), PLANT_DTYPE)
    for i, (ident, label, x, y, r, treatable) in enumerate(rows):
        out[i]["id"], out[i]["label"], out[i]["x"], out[i]["y"], out[i]["radius"] = ident, label, x, y, r
        out[i]["treatable"] = treatable
    return out


def test_weeds_still_ahead_of_the_camera_at_the_end_are_counted_apart():
    # the robot drives from x = 0 to 1 m along x; the camera is 0.9 m ahead of base_link: it passes over
    # x <= 1.9 m, so the weed at 2.5 m (seen from afar at the end) is treatable but not passed over
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    truth = SimulatedTruth(truth_table([(1, WEED, 1.0, 0.0, 0.02), (2, WEED, 2.5, 0.0, 0.02), (3, CROP, 1.85, 0.5, 0.05)]),
                           np.array([T0, T0 + S]), poses, poses, camera_x=0.9)
    assert truth.passed_camera(np.array([[1.0, 0.0], [2.5, 0.0], [1.9, 3.0], [1.95, 0.0]])).tolist() == [True, False, True, False]
    frames = [plants([(10, WEED, 1.0, 0.0, 0.02, 1)])]
    drive = MappedDrive([T0], frames, np.zeros(0), {1: 50, 2: 50, 3: 50}, 0.05, {})
    s = score_plants(drive, truth)
    assert (s["treatable_weeds"], s["treatable_weeds_found"]) == (2, 1)
    assert (s["treatable_weeds_passed"], s["treatable_passed_found"], s["treatable_passed_found_rate"]) == (1, 1, 1.0)
    rows = {r["gt_id"]: r for r in s["table"]}
    assert rows[1]["passed_camera"] is True and rows[2]["passed_camera"] is False and rows[3]["passed_camera"] is None
    assert "| False |" in "\n".join(plant_table(s))
    # without a camera mount (synthetic truth) every plant counts as passed over
    plain = score_plants(drive, SimulatedTruth(truth.instances, truth.stamps, poses, poses))
    assert plain["treatable_weeds_passed"] == plain["treatable_weeds"] == 2


def test_score_plants_counts_found_false_strikes_crop_hits_and_id_switches():
    # odometry 1 m ahead of the truth in x: the true centres are moved into odom before matching
    truth = SimulatedTruth(
        truth_table([(1, CROP, 0.0, 0.0, 0.1), (2, WEED, 0.5, 0.0, 0.02), (3, WEED, 1.0, 0.0, 0.02),
                     (4, WEED, 0.14, 0.0, 0.02), (5, CROP, 2.0, 0.0, 0.1), (6, WEED, 3.0, 0.0, 0.02)]),
        np.array([T0, T0 + 10 * S]), np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.zeros((2, 3)))
    frames = [
        plants([(10, CROP, 1.0, 0.0, 0.1, 0), (11, WEED, 1.51, 0.0, 0.02, 1), (12, WEED, 2.0, 0.0, 0.02, 1)]),
        plants([(10, CROP, 1.0, 0.0, 0.1, 0), (13, WEED, 1.52, 0.0, 0.02, 1), (12, WEED, 2.0, 0.0, 0.02, 1),
                (14, WEED, 3.0, 0.05, 0.02, 1), (15, WEED, 3.5, 0.5, 0.02, 1)]),
    ]
    counts = {1: 50, 2: 50, 3: 50, 4: 50, 5: 50}  # weed 6 never seen
    drive = MappedDrive([T0, T0 + S], frames, np.zeros(0), counts, 0.05, {})
    s = score_plants(drive, truth)
    assert s["treatable_weeds"] == 2  # weeds 2 and 3; weed 4 touches crop 1
    assert s["treatable_weeds_found"] == 2 and s["treatable_found_rate"] == 1.0
    assert s["targets"] == 5 and s["false_strikes"] == 2  # ids 14 and 15 are on no weed
    assert s["crop_plants"] == 2 and s["crop_plants_hit"] == 1  # target 14 is inside crop 5's protection zone
    assert s["target_error_median_m"] == pytest.approx(0.005)  # weed 2: 1 cm (id 11), weed 3: 0 cm
    assert s["id_switches_per_plant"] == pytest.approx(1 / 4)  # weed 2 had ids 11 then 13
    assert s["weeds_seen"] == 3 and s["weeds_found_any"] == 2
    assert {r["gt_id"] for r in s["table"]} == {1, 2, 3, 4, 5}


def test_score_plants_moves_the_truth_into_odom_at_each_reports_newest_evidence():
    # odometry gains 1 cm/s on the truth in x; a weed observed (last_seen) at T0 stays in the reports for 5 s:
    # the map holds it where odometry placed it at T0, so it is scored against the truth at T0, not at T0 + 5 s
    truth = SimulatedTruth(truth_table([(1, WEED, 0.5, 0.0, 0.02)]), T0 + np.arange(11) * S,
                           np.column_stack([np.arange(11) * 0.01, np.zeros(11), np.zeros(11)]), np.zeros((11, 3)))
    frames = []
    for k in range(6):
        row = plants([(7, WEED, 0.501, 0.0, 0.02, 1)])
        row["last_seen"] = T0
        frames.append(row)
    drive = MappedDrive([T0 + k * S for k in range(6)], frames, np.zeros(0), {1: 50}, 0.05, {})
    s = score_plants(drive, truth)
    assert s["treatable_weeds_found"] == 1 and s["false_strikes"] == 0
    assert s["target_error_median_m"] == pytest.approx(0.001)
    assert s["id_switches_per_plant"] == 0.0


def test_the_published_plants_cloud_scores_like_the_core_plants():
    from weedseg_ros.core.plant_map import plants_cloud
    from weedseg_ros.tools.plants import plants_from_cloud, published_drive

    m = PlantMap(PlantMapConfig(voxel_size=0.01, link_distance=0.02, confirm_updates=1, update_period=0.0))
    weed = disc(0.4, 0, 0.02)
    frames, stamps, messages = [], [], []
    for k in range(3):
        plants = m.update(cloud(np.vstack([disc(0, 0, 0.06), weed]), np.r_[np.full(len(disc(0, 0, 0.06)), CROP),
                                                                            np.full(len(weed), WEED)]), T0 + k * S)
        frames.append(plants.copy())
        stamps.append(T0 + k * S)
        messages.append((T0 + k * S, plants_cloud(plants)))
    back = plants_from_cloud(messages[-1][1])
    assert np.array_equal(back["id"], frames[-1]["id"]) and np.array_equal(back["last_seen"], frames[-1]["last_seen"])
    assert np.allclose(back["x"], frames[-1]["x"], atol=1e-6) and np.array_equal(back["treatable"], frames[-1]["treatable"])
    classified = cloud(weed, WEED, gt_instance=np.full(len(weed), 2, np.uint16))
    truth = SimulatedTruth(truth_table([(1, CROP, 0.0, 0.0, 0.06), (2, WEED, 0.4, 0.0, 0.02)]), np.array([T0, T0 + 10 * S]),
                           np.zeros((2, 3)), np.zeros((2, 3)))
    published = published_drive(messages[::-1], [classified] * 3, 0.05)  # arrival order does not matter
    assert published.stamps == stamps and published.instance_points == {2: 3 * len(weed)}
    core = MappedDrive(stamps, frames, np.zeros(0), {2: 3 * len(weed)}, 0.05, {})
    got, expected = score_plants(published, truth), score_plants(core, truth)
    assert got["treatable_weeds_found"] == expected["treatable_weeds_found"] == 1
    for key, value in expected.items():
        if key == "table":
            assert [{**r, "error_m": pytest.approx(r["error_m"], abs=1e-6)} for r in value] == got[key]
        else:
            assert got[key] == (value if value is None else pytest.approx(value, abs=1e-6)), key


def test_truth_labelled_puts_the_ground_truth_in_place_of_the_classifiers_labels():
    from weedseg_ros.errors import BagError
    from weedseg_ros.tools.plants import truth_labelled

    pts = disc(0.0, 0.0, 0.03)
    classified = cloud(pts, CROP, 0.4, gt_label=np.full(len(pts), WEED, np.uint8), n_obs=np.full(len(pts), 2, np.uint16),
                       point_id=np.arange(len(pts), dtype=np.uint32))
    oracle = truth_labelled(classified)
    assert (oracle["label"] == WEED).all() and (oracle["confidence"] == 1.0).all()
    for name in ("x", "y", "z", "n_obs", "point_id", "gt_label"):
        assert np.array_equal(oracle[name], classified[name]), name
    assert (classified["label"] == CROP).all()  # the input is left alone
    with pytest.raises(BagError, match="gt_label"):
        truth_labelled(cloud(pts, CROP))


def replay_one_cloud(monkeypatch, bag_dir, classified, n_frames):
    """The offline runner, patched to yield ``classified`` as every one of ``n_frames`` frames (1 s apart) of the
    recording ``bag_dir`` (an empty calibration), mapped by the graph's plant mapper."""
    import weedseg_ros.tools.runner as runner

    def fake_run(bag_dir, *, graph, max_frames=None):
        for k in range(n_frames):
            stamp = T0 + k * S
            yield runner.FrameResult(stamp, None, None, classified, (0.0, 0.0, 0.0), graph._map(classified, stamp))

    monkeypatch.setattr(runner, "run_recording", fake_run)
    (bag_dir / "calibration.yaml").write_text("{}\n")


def test_map_drives_feeds_the_oracle_map_the_truth_and_the_node_map_the_classifier(monkeypatch, tmp_path):
    """One run, two plant maps with the node's configuration: the classifier calls a weed crop (no target),
    the oracle map sees it as the weed it is (a target); both share the frames and the observed instances."""
    from weedseg_ros.errors import ConfigError
    from weedseg_ros.tools.plants import map_drives, map_recording

    crop, weed = disc(0.0, 0.0, 0.06), disc(0.4, 0.0, 0.03)
    pts = np.vstack([crop, weed])
    gt = np.r_[np.full(len(crop), CROP), np.full(len(weed), WEED)].astype(np.uint8)
    classified = cloud(pts, CROP, 0.9, gt_label=gt, gt_instance=np.r_[np.full(len(crop), 1), np.full(len(weed), 2)].astype(np.uint16))

    replay_one_cloud(monkeypatch, tmp_path, classified, 5)
    drives = map_drives(tmp_path, None, sources=("classifier", "truth"), plant_mapper={"confirm_updates": 2})
    for source, labels in (("classifier", [CROP, CROP]), ("truth", [CROP, WEED])):
        drive = drives[source]
        assert drive.stamps == [T0 + k * S for k in range(5)]
        assert drive.instance_points == {1: 5 * len(crop), 2: 5 * len(weed)}
        assert drive.plants[0].size == 0  # confirm_updates from the node's parameters holds for both maps
        last, _ = drive.last_states()
        assert sorted(last["label"].tolist()) == labels, source
    oracle, _ = drives["truth"].last_states()
    assert oracle["treatable"][oracle["label"] == WEED].tolist() == [1]
    assert map_recording(tmp_path, None, labels="truth").plants[-1]["label"].tolist() == [CROP, WEED]
    with pytest.raises(ConfigError, match="label sources"):
        map_drives(tmp_path, None, sources=("ground",))


def test_the_instance_oracle_keeps_touching_plants_apart(monkeypatch, tmp_path):
    """Two weeds growing into each other and a weed against a crop plant: the oracle (true labels, one map) has
    one weed plant for the two and none for the weed the crop plant swallowed; the instance oracle (one map per
    true plant) has the three weeds, each at its own centre, the one against the crop protected (no target)."""
    from weedseg_ros.errors import BagError
    from weedseg_ros.tools.plants import InstanceMaps, map_drives

    crop, against = disc(0.0, 0.0, 0.06), disc(0.085, 0.0, 0.02)
    left, right = disc(0.40, 0.0, 0.03), disc(0.46, 0.0, 0.03)
    parts = [(crop, CROP, 1), (against, WEED, 2), (left, WEED, 3), (right, WEED, 4)]
    pts = np.vstack([p for p, _, _ in parts])
    gt = np.concatenate([np.full(len(p), label) for p, label, _ in parts]).astype(np.uint8)
    instance = np.concatenate([np.full(len(p), i) for p, _, i in parts]).astype(np.uint16)
    classified = cloud(pts, CROP, 0.9, gt_label=gt, gt_instance=instance,
                       point_id=np.arange(len(pts), dtype=np.uint32))

    replay_one_cloud(monkeypatch, tmp_path, classified, 3)
    drives = map_drives(tmp_path, None, sources=("truth", "instances"), plant_mapper={"confirm_updates": 1})
    oracle, _ = drives["truth"].last_states()
    assert sorted(oracle["label"].tolist()) == [CROP, WEED]  # the pair merged, the weed against the crop swallowed
    each, _ = drives["instances"].last_states()
    weeds = each[each["label"] == WEED]
    assert weeds.size == 3 and (each["label"] == CROP).sum() == 1
    assert np.unique(each["id"]).size == 4
    for (p, _, i), treatable in ((parts[1], 0), (parts[2], 1), (parts[3], 1)):
        w = weeds[np.argmin(np.hypot(weeds["x"] - p[:, 0].mean(), weeds["y"] - p[:, 1].mean()))]
        assert np.hypot(w["x"] - p[:, 0].mean(), w["y"] - p[:, 1].mean()) <= 1e-6 and w["treatable"] == treatable
    assert drives["instances"].voxels.size >= drives["truth"].voxels.size  # a voxel shared by two plants is in both maps
    with pytest.raises(BagError, match="gt_instance"):
        InstanceMaps(PlantMapConfig()).update(cloud(pts, CROP), T0)


def test_a_weed_is_seen_by_its_returns_each_counted_once():
    """A weed of 4 returns that sit in 10 consecutive clouds has 4 returns, not 40: below min_points it is not
    a weed the map must find; a cloud without point_id counts its rows."""
    from weedseg_ros.tools.plants import InstanceReturns

    returns = InstanceReturns()
    pts = disc(0.0, 0.0, 0.01)[:4]
    for k in range(10):
        ids = np.arange(k, k + 4, dtype=np.uint32) if k < 8 else np.arange(7, 11, dtype=np.uint32)  # new returns come
        returns.add(cloud(pts, WEED, gt_instance=np.full(4, 5, np.uint16), point_id=ids, n_obs=np.array([1, 1, 1, 0], np.uint16)))
    assert returns.counts() == {5: 10}  # ids 0..9 observed; id 10 never observed
    returns.add(cloud(pts, WEED, gt_instance=np.full(4, 6, np.uint16)))
    returns.add(cloud(pts, WEED))  # no ground truth: nothing
    assert returns.counts() == {5: 10, 6: 4}
    truth = SimulatedTruth(truth_table([(5, WEED, 0.5, 0.0, 0.02)]), np.array([T0, T0 + S]), np.zeros((2, 3)), np.zeros((2, 3)))
    drive = MappedDrive([T0], [plants([])], np.zeros(0), {5: 9}, 0.05, {})
    assert score_plants(drive, truth)["treatable_weeds"] == 0
    assert score_plants(MappedDrive([T0], [plants([])], np.zeros(0), {5: 10}, 0.05, {}), truth)["treatable_weeds"] == 1


def test_evaluate_oracle_labels_scores_both_label_sources_of_one_run(monkeypatch, tmp_path):
    """``weedseg_ros evaluate --plants --oracle-labels``: one map_drives run with both sources, each scored and
    written (plants.md sections, a top view each, plant_metrics.json by bag and source); without the flag only
    the classifier's."""
    import argparse
    import json

    import weedseg_ros.tools.plants as plant_tools
    from weedseg_ros.tools import evaluate

    truth = SimulatedTruth(truth_table([(1, CROP, 0.0, 0.0, 0.06), (2, WEED, 0.4, 0.0, 0.02)]), np.array([T0, T0 + S]),
                           np.zeros((2, 3)), np.zeros((2, 3)))
    frames = {"classifier": plants([(7, CROP, 0.4, 0.0, 0.02, 0)]), "truth": plants([(7, WEED, 0.4, 0.0, 0.02, 1)]),
              "instances": plants([(7, WEED, 0.4, 0.0, 0.02, 1)])}
    calls = []

    def fake_drives(bag, model, *, sources, **kwargs):
        calls.append(tuple(sources))
        return {s: MappedDrive([T0], [frames[s]], mapped().voxels(), {1: 50, 2: 50}, 0.05, {}) for s in sources}

    monkeypatch.setattr(plant_tools, "map_drives", fake_drives)
    monkeypatch.setattr(plant_tools, "simulated_truth", lambda bag: truth)
    parser = argparse.ArgumentParser()
    evaluate.add_arguments(parser)
    args = parser.parse_args(["--bag", "drive", "--model", "m.npz", "--report", str(tmp_path), "--plants", "--oracle-labels"])
    results = evaluate.write_plant_report(args, None, tmp_path)
    assert calls == [("classifier", "truth", "instances")]
    assert results["drive"]["classifier"]["treatable_weeds_found"] == 0
    assert results["drive"]["truth"]["treatable_weeds_found"] == 1
    assert json.loads((tmp_path / "plant_metrics.json").read_text())["drive"]["truth"]["targets"] == 1
    report = (tmp_path / "plants.md").read_text()
    assert "## drive: classifier's labels" in report and "## drive: ground-truth labels (oracle)" in report
    assert "| 2 | weed | 0.400 | 0.000 | 0.020 | True | True | [7] | False | n/a | called crop |" in report
    assert (tmp_path / "plants_drive.png").is_file() and (tmp_path / "plants_drive_truth.png").is_file()
    assert "## drive: ground-truth labels and plants (instance oracle)" in report
    assert (tmp_path / "plants_drive_instances.png").is_file()
    args = parser.parse_args(["--bag", "drive", "--model", "m.npz", "--report", str(tmp_path), "--plants"])
    assert set(evaluate.write_plant_report(args, None, tmp_path)["drive"]) == {"classifier"}


def test_every_treatable_weed_missed_gets_the_reason_of_the_plant_reported_nearest_it():
    truth = SimulatedTruth(
        truth_table([(1, CROP, 0.0, 0.0, 0.1), (2, WEED, 0.5, 0.0, 0.02), (3, WEED, 1.0, 0.0, 0.02),
                     (4, WEED, 1.5, 0.0, 0.02), (5, WEED, 2.0, 0.0, 0.02), (6, WEED, 2.5, 0.0, 0.02),
                     (7, WEED, 3.0, 0.0, 0.02), (8, WEED, 3.5, 0.0, 0.02)]),
        np.array([T0, T0 + 10 * S]), np.zeros((2, 3)), np.zeros((2, 3)))
    reports = plants([(10, CROP, 0.0, 0.0, 0.1, 0), (11, WEED, 0.505, 0.0, 0.02, 1),  # weed 2 found
                      (12, CROP, 1.5, 0.0, 0.04, 0),  # weed 4 called crop
                      (13, WEED, 2.06, 0.0, 0.05, 1),  # weed 5: 6 cm off, its disc reaches the weed
                      (14, WEED, 2.5, 0.0, 0.02, 0), (15, WEED, 3.0, 0.0, 0.02, 0),  # too near a crop, unsure
                      (16, WEED, 3.6, 0.0, 0.02, 1)])  # 10 cm off, its disc 5 cm short of weed 8
    reports["distance_to_crop"] = [np.inf, 0.4, 1.4, 1.9, 0.03, 1.0, 3.4]
    drive = MappedDrive([T0], [reports], np.zeros(0), {i: 50 for i in range(1, 9)}, 0.05, {})
    s = score_plants(drive, truth)
    missed = {r["gt_id"]: r["missed"] for r in s["table"]}
    assert missed == {1: None, 2: None, 3: "not reported", 4: "called crop", 5: "off centre", 6: "near crop",
                      7: "unsure", 8: "not reported"}
    assert s["treatable_weeds"] == 7 and s["treatable_weeds_found"] == 1
    assert [s[missed_key(reason)] for reason in MISS_REASONS] == [2, 1, 1, 1, 1]
    assert missed_summary(s) == "2 not reported, 1 called crop, 1 off centre, 1 near crop, 1 unsure"
    table = plant_table(s)
    assert table[0].endswith("| why missed |") and any(line.endswith("| near crop |") for line in table)
    from weedseg_ros.tools.demo import plants_section

    section = plants_section(s)
    assert f"- treatable weeds missed, why: {missed_summary(s)}" in section and all(line in section for line in table)
