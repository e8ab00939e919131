"""Paper 000's sensor set-up offline: a simulated line-scan drive (LaserScan + camera) through the runner,
trained on and evaluated.

A LaserScan carries no labels: the simulator's ``/sim/scan_points`` hold them, joined to the returns at the
graph's door (``gt_checks.ScanGroundTruth``) and after the graph by the points' age and beam angle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, WEED


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """A short simulated boxwood drive: inclined line scanner, bayer camera, IMU."""
    import dataclasses

    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording

    config = sim_config("boxwood", "linescan", seconds=2.5, seed=7, day=2)
    config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=True))
    bag = tmp_path_factory.mktemp("linescan") / "drive"
    simulate_recording(config, bag, progress=False)
    return bag


@pytest.fixture(scope="module")
def table(drive: Path):
    from weedseg_ros.core.features import FeatureConfig
    from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files

    config = GraphParameters.from_files(recording_param_files(drive)).config("feature_extractor", FeatureConfig)
    return load_feature_table([drive], config, max_points_per_frame=800)


def test_every_line_scan_return_carries_its_ground_truth_through_the_graph(table):
    from weedseg_ros.tools.training import trainable_mask

    trainable = trainable_mask(table.X, table.gt_label)
    assert trainable.mean() > 0.95, f"only {trainable.mean():.3f} of the visible returns are trainable"
    counts = {c: int(np.count_nonzero(table.gt_label == c)) for c in (SOIL, CROP, WEED, NO_LABEL)}
    assert counts[SOIL] > 1000 and counts[CROP] > 200 and counts[WEED] > 20, counts
    assert counts[NO_LABEL] == 0, counts  # every return found its beam in /sim/scan_points


def test_ground_truth_by_age_and_angle_equals_the_labels_joined_at_the_door(drive: Path):
    """What the demo scores the nodes' classified clouds with (they come from LaserScans, without labels)."""
    from weedseg_ros.core.cloud import with_fields
    from weedseg_ros.tools.gt_checks import ScanGroundTruth
    from weedseg_ros.tools.runner import run_recording

    truth = ScanGroundTruth.from_bag(drive)
    assert truth is not None and truth.label.shape[0] == truth.stamps.size
    checked = 0
    for result in run_recording(drive, extract_features=False, max_frames=12):
        cloud = result.coloured.cloud.reshape(-1)
        assert np.array_equal(truth.labels_of_cloud(cloud, result.stamp_ns), cloud["gt_label"])
        checked += cloud.shape[0]
        # A return moved to another beam is not given that beam's label.
        shifted = with_fields(cloud, {"angle": cloud["angle"] + np.float32(truth.angle_increment)})
        relabelled = truth.labels_of_cloud(shifted, result.stamp_ns)
        assert np.mean(relabelled == NO_LABEL) > 0.9
    assert checked > 20_000


def test_train_and_evaluate_a_line_scan_drive(drive: Path, table, tmp_path: Path):
    from weedseg_ros.core.model_file import load_model
    from weedseg_ros.tools import evaluate, train

    model_path = tmp_path / "ls.npz"
    assert train.main(["--bag", str(drive), "--labels", "gt", "--model", "svm", "--out", str(model_path),
                       "--grid", "C=10;gamma_factor=1", "--cv", "0", "--max-points", "3000"]) == 0
    model = load_model(model_path)
    assert model.metadata["training"]["class_counts"].keys() == {"soil", "crop", "weed"}
    labels, _ = model.classifier.predict(table.X)
    known = table.gt_label <= WEED
    assert np.mean(labels[known] == table.gt_label[known]) > 0.9
    assert evaluate.main(["--bag", str(drive), "--model", str(model_path), "--report", str(tmp_path / "eval")]) == 0
    assert "accuracy" in (tmp_path / "eval" / "report.md").read_text()
    auto = train.main(["--bag", str(drive), "--labels", "auto", "--model", "svm", "--out", str(tmp_path / "auto.npz"),
                       "--grid", "C=10;gamma_factor=1", "--cv", "0", "--max-points", "3000"])
    assert auto == 0 and load_model(tmp_path / "auto.npz").metadata["training"]["label_source"] == "auto"


def test_the_demo_says_the_imu_gave_roll_and_pitch_where_the_recording_has_one(drive: Path):
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.tools.demo import REPO_CONFIG, roll_pitch_source
    from weedseg_ros.tools.runner import GraphParameters, recording_param_files

    params = GraphParameters.from_files(recording_param_files(drive, REPO_CONFIG))
    with BagReader(drive) as reader:
        assert roll_pitch_source(params, reader.topics).startswith("the IMU (/imu, imu_mode replace")
        without_imu = {t: v for t, v in reader.topics.items() if t != "/imu"}
    text = roll_pitch_source(params, without_imu)
    assert text.startswith("the ground line") and "has no /imu" in text and "geometric limit" in text
    no_imu = GraphParameters.from_files(recording_param_files(drive, REPO_CONFIG), {"pose_corrector": {"imu_mode": "none"}})
    assert "has no /imu" not in roll_pitch_source(no_imu, without_imu)


def test_the_imu_gives_the_line_scan_robot_its_roll_and_pitch(drive: Path):
    """The recording's calibration turns the IMU on (imu_mode replace): roll/pitch within 0.3 deg RMS of the
    true pose; the ground line alone cannot see the roll the wheels set on the ridged field."""
    from weedseg_ros.tools.gt_checks import ground_pose_errors
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files

    def rms(overrides):
        graph = OfflineGraph(GraphParameters.from_files(recording_param_files(drive), overrides), extract_features=False)
        errors = ground_pose_errors(drive, graph)
        assert errors.shape == (62, 3)  # every scan of 2.5 s at 25 Hz
        return np.degrees(np.sqrt(np.mean(errors[:, :2] ** 2, axis=0)))

    with_imu, without = rms(None), rms({"pose_corrector": {"imu_mode": "none"}})
    assert np.all(with_imu < 0.3), with_imu
    assert without[0] > 2 * with_imu[0], (without, with_imu)


def test_pose_errors_of_a_recording_without_an_imu(tmp_path: Path):
    """A drive without /imu (the VLP-16 demo's) is scored too: the IMU topic is optional."""
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording
    from weedseg_ros.tools.gt_checks import ground_pose_errors
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files

    drive = tmp_path / "vlp16"
    simulate_recording(sim_config("boxwood", "vlp16", seconds=0.5, seed=3, day=1), drive, progress=False)
    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(drive)), extract_features=False)
    errors = ground_pose_errors(drive, graph)
    assert errors.shape[0] >= 4 and np.all(np.isfinite(errors))
