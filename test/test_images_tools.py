"""``weedseg_ros train-images`` / ``evaluate-images`` on a small synthetic folder and on the simulator's export."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from weedseg_ros.core.features import FeatureExtractor, feature_config_from_dict
from weedseg_ros.core.image_dataset import ImageDataset, decode_annotation, read_rgb, write_returns, write_sample
from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.core.model_file import load_model
from weedseg_ros.tools.cli import main
from weedseg_ros.tools.images import NORMALISATION_CHOICES, predict_image


def _synthetic_folder(root, n_images: int = 6, size=(48, 64), seed: int = 0) -> None:
    """Brown soil; smooth dark-green crop discs; small, noisy, yellow-green weed discs; a light and a cover
    that change from image to image; the first two thirds in the split's train part."""
    rng = np.random.default_rng(seed)
    height, width = size
    yy, xx = np.mgrid[:height, :width]
    for i in range(n_images):
        labels = np.zeros(size, np.uint8)
        rgb = np.array([120.0, 90.0, 65.0]) + rng.normal(0, 6, (height, width, 1))
        for _ in range(1 + i % 2):
            cy, cx, r = rng.uniform(10, height - 10), rng.uniform(10, width - 10), rng.uniform(7, 10)
            labels[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = CROP
        for _ in range(2 + i % 3):
            cy, cx, r = rng.uniform(4, height - 4), rng.uniform(4, width - 4), rng.uniform(2.5, 4)
            labels[((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r) & (labels == SOIL)] = WEED
        crop, weed = labels == CROP, labels == WEED
        rgb[crop] = np.array([50.0, 120.0, 45.0]) + rng.normal(0, 3, (int(crop.sum()), 1))
        rgb[weed] = np.array([120.0, 170.0, 40.0]) + rng.normal(0, 25, (int(weed.sum()), 1))
        light = rng.uniform(0.8, 1.2) * np.array([1.0, rng.uniform(0.95, 1.05), rng.uniform(0.85, 1.15)])
        write_sample(root, f"{i + 1:03d}", np.clip(rgb * light, 0, 255).astype(np.uint8), labels)
    train = ", ".join(str(i + 1) for i in range(2 * n_images // 3))
    test = ", ".join(str(i + 1) for i in range(2 * n_images // 3, n_images))
    (root / "train_test_split.yaml").write_text(f"train: [{train}]\ntest: [{test}]\n")


def test_train_and_evaluate_images_on_a_synthetic_folder(tmp_path, capsys):
    data = tmp_path / "data"
    _synthetic_folder(data)
    model_path = tmp_path / "model.npz"
    assert main(["train-images", str(data), "--out", str(model_path), "--windows", "5,9", "--pixels-per-class", "60",
                 "--grid", "C=1,10;gamma_factor=0.3,1"]) == 0
    printed = capsys.readouterr().out
    assert "s/image" in printed and "chosen_because" in printed
    model = load_model(model_path)
    summary = model.metadata["training"]
    chosen = summary["image_training"]
    assert summary["cv_grouping"] == "image" and summary["n_frames"] == 4
    assert chosen["images"] == ["001", "002", "003", "004"]
    assert chosen["normalisation"] in NORMALISATION_CHOICES and chosen["window_px"] in (5, 9)
    tried = {(c["normalisation"], c["window"]) for c in chosen["candidates"]}
    assert {(n, 9) for n in NORMALISATION_CHOICES} <= tried and len(tried) == 5
    best = max(chosen["candidates"], key=lambda c: c["cv_score"])
    assert (best["normalisation"], best["window"]) == (chosen["normalisation"], chosen["window_px"])
    config = feature_config_from_dict(model.feature_config)
    assert config.gray_window == chosen["window_px"] and config.normalisation == chosen["normalisation"]

    report, predictions = tmp_path / "report", tmp_path / "pred"
    assert main(["evaluate-images", str(data), "--model", str(model_path), "--report", str(report),
                 "--predictions", str(predictions)]) == 0
    assert "features" in capsys.readouterr().out
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["images"] == ["005", "006"]
    pixels = metrics["pixels"]
    assert pixels["accuracy"] > 0.9 and pixels["vegetation_soil_accuracy"] > 0.95
    assert pixels["crop_weed_accuracy"] > pixels["all_weed_baseline"]
    assert metrics["regions"]["crop_regions"] >= 2 and "region_accuracy" in metrics["regions_region_vote"]
    assert metrics["seconds_per_image"]["features"] > 0
    text = (report / "report.md").read_text()
    assert "after the region vote" in text and "prediction_005.png" in text and (report / "prediction_005.png").is_file()
    # the predictions are the model's labels, in the annotation colour code
    dataset = ImageDataset.open(data)
    labels, _, _ = predict_image(model, FeatureExtractor(config, model.colour_reference), dataset.image("006"))
    written = decode_annotation(read_rgb(predictions / "006_annotation.png"))
    assert np.array_equal(written, labels)


def test_evaluate_images_ids_override_and_a_stride(tmp_path):
    data = tmp_path / "data"
    _synthetic_folder(data, n_images=3, seed=1)
    model_path = tmp_path / "model.npz"
    assert main(["train-images", str(data), "--out", str(model_path), "--ids", "1", "2", "--normalisation", "none",
                 "--windows", "7", "--pixels-per-class", "40", "--grid", "C=10;gamma_factor=1"]) == 0
    chosen = load_model(model_path).metadata["training"]["image_training"]
    assert chosen["images"] == ["001", "002"] and [c["normalisation"] for c in chosen["candidates"]] == ["none"]
    report = tmp_path / "report"
    assert main(["evaluate-images", str(data), "--model", str(model_path), "--report", str(report), "--ids", "3",
                 "--stride", "2"]) == 0
    metrics = json.loads((report / "metrics.json").read_text())
    assert metrics["images"] == ["003"] and metrics["stride"] == 2 and metrics["pixels"]["n_evaluated"] > 0
    assert main(["train-images", str(tmp_path / "nowhere"), "--out", str(model_path)]) == 2


def test_the_simulators_frames_exported_as_a_folder_train_and_evaluate(tmp_path):
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.image_export import export_image_dataset

    config = sim_config("boxwood", "vlp16", seconds=3.0, seed=1, day=1)
    # an rgb8 camera (no Bayer mosaic to demosaic at this small size): the frames are the renders
    config = dataclasses.replace(config, camera=dataclasses.replace(config.camera, width=160, height=120, bayer=False))
    ids = export_image_dataset(config, tmp_path / "sim", every=5)
    dataset = ImageDataset.open(tmp_path / "sim")
    assert dataset.ids == tuple(ids) and len(ids) == 6
    assert dataset.select("train") == tuple(ids[:3]) and dataset.select("test") == tuple(ids[3:])
    assert dataset.camera["focal_length_px"] == pytest.approx(560.0 * 160 / 640)
    assert 0.9 < dataset.camera["camera_height_m"] < 1.5  # 1 m up, looking 65 degrees down
    rgb, labels = dataset.sample(ids[0])
    assert rgb.shape == (120, 160, 3) and {SOIL, CROP} <= set(np.unique(labels).tolist())
    model_path = tmp_path / "sim.npz"
    assert main(["train-images", str(tmp_path / "sim"), "--out", str(model_path), "--normalisation", "soil_balance",
                 "--windows", "9", "--pixels-per-class", "80", "--grid", "C=1,10;gamma_factor=1"]) == 0
    report = tmp_path / "report"
    assert main(["evaluate-images", str(tmp_path / "sim"), "--model", str(model_path), "--report", str(report)]) == 0
    pixels = json.loads((report / "metrics.json").read_text())["pixels"]
    assert pixels["vegetation_soil_accuracy"] > 0.9 and pixels["accuracy"] > 0.8


def test_simulate_exports_images_without_a_recording(tmp_path, capsys):
    out = tmp_path / "frames"
    assert main(["simulate", "--seconds", "1", "--width", "64", "--height", "48", "--export-images", str(out),
                 "--export-every", "4", "--no-progress"]) == 0
    assert "annotated frames" in capsys.readouterr().out
    assert len(ImageDataset.open(out).ids) == 3 and not (tmp_path / "metadata.yaml").exists()
    with pytest.raises(SystemExit):
        main(["simulate", "--bogus"])


def _cheap_model(tmp_path, data):
    model_path = tmp_path / "model.npz"
    assert main(["train-images", str(data), "--out", str(model_path), "--ids", "1", "2", "--normalisation", "none",
                 "--windows", "7", "--pixels-per-class", "40", "--grid", "C=10;gamma_factor=1"]) == 0
    return model_path


def test_unknown_predictions_are_written_as_background_with_a_mask_of_their_own(tmp_path):
    data = tmp_path / "data"
    _synthetic_folder(data, n_images=3, seed=1)
    model_path = _cheap_model(tmp_path, data)
    report, predictions = tmp_path / "report", tmp_path / "pred"
    assert main(["evaluate-images", str(data), "--model", str(model_path), "--report", str(report), "--ids", "3",
                 "--predictions", str(predictions), "--unknown-below", "0.9"]) == 0
    model = load_model(model_path)
    extractor = FeatureExtractor(feature_config_from_dict(model.feature_config), model.colour_reference)
    labels, _, _ = predict_image(model, extractor, ImageDataset.open(data).image("003"), unknown_below=0.9)
    unknown = labels == UNKNOWN
    assert 0 < unknown.sum() < unknown.size
    written = read_rgb(predictions / "003_annotation.png")
    colours = {tuple(c) for c in np.unique(written.reshape(-1, 3), axis=0).tolist()}
    assert colours <= {(0, 0, 0), (0, 255, 0), (255, 0, 0)}  # the public code only
    assert np.array_equal(decode_annotation(written), np.where(unknown, SOIL, labels))
    mask = cv2.imread(str(predictions / "unknown" / "003_unknown.png"), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and np.array_equal(mask == 255, unknown) and set(np.unique(mask)) <= {0, 255}
    counted = json.loads((report / "metrics.json").read_text())["predictions"]
    assert counted["unknown_pixels"] == int(unknown.sum()) and counted["unknown_by_image"] == {"003": int(unknown.sum())}
    assert f"{int(unknown.sum())} UNKNOWN pixels" in (report / "report.md").read_text()


def test_evaluate_images_at_the_returns_scores_their_pixels_against_the_3d_truth(tmp_path):
    data = tmp_path / "data"
    _synthetic_folder(data, n_images=3, seed=1)
    model_path = _cheap_model(tmp_path, data)
    dataset = ImageDataset.open(data)
    rgb, truth = dataset.sample("003")
    model = load_model(model_path)
    extractor = FeatureExtractor(feature_config_from_dict(model.feature_config), model.colour_reference)
    labels, _, _ = predict_image(model, extractor, rgb)
    rng = np.random.default_rng(5)
    rows, cols = rng.integers(0, truth.shape[0], 300), rng.integers(0, truth.shape[1], 300)
    gt = truth[rows, cols].copy()
    gt[:30] = np.where(gt[:30] == SOIL, CROP, SOIL)  # 30 returns whose 3-D class is not their pixel's
    graph = labels[rows, cols].copy()
    graph[-40:] = np.where(graph[-40:] == WEED, CROP, WEED)  # the graph calls 40 of them otherwise
    u = (cols + rng.uniform(-0.49, 0.49, 300)).astype(np.float32)  # still rounded to their pixel
    v = (rows + rng.uniform(-0.49, 0.49, 300)).astype(np.float32)
    write_returns(data, "003", u=np.append(u, [-3.0, np.nan]), v=np.append(v, [4.0, 2.0]),
                  gt_label=np.append(gt, [CROP, CROP]), graph_label=np.append(graph, [CROP, CROP]))
    report = tmp_path / "report"
    assert main(["evaluate-images", str(data), "--model", str(model_path), "--report", str(report), "--ids", "3",
                 "--at-returns"]) == 0
    at = json.loads((report / "metrics.json").read_text())["at_returns"]
    assert at["returns"] == 300  # the two outside the image are left out
    assert at["labels_equal_graph"] == pytest.approx(260 / 300)
    assert at["image_tools"]["accuracy"] == pytest.approx(np.mean(labels[rows, cols] == gt))
    assert at["graph"]["accuracy"] == pytest.approx(np.mean(graph == gt))
    assert at["annotation"]["accuracy"] == pytest.approx(270 / 300)
    assert at["image_tools_vs_annotation"]["accuracy"] == pytest.approx(np.mean(labels[rows, cols] == truth[rows, cols]))
    edge = at["image_tools_edge"]["n_evaluated"]
    assert 0 < edge < 300 and edge + at["image_tools_interior"]["n_evaluated"] == 300
    assert at["edge_share"] == pytest.approx(edge / 300)
    assert "At the lidar returns" in (report / "report.md").read_text()
    (data / "returns" / "003_returns.npz").unlink()
    assert main(["evaluate-images", str(data), "--model", str(model_path), "--report", str(report), "--ids", "3",
                 "--at-returns"]) == 2  # no returns file: a one-line error


def test_export_returns_gives_the_graphs_returns_per_frame_and_evaluate_images_matches_the_graph(tmp_path):
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.image_export import export_image_dataset
    from weedseg_ros.sim.recording import simulate_recording

    config = sim_config("boxwood", "vlp16", seconds=1.5, seed=3, day=1)
    config = dataclasses.replace(config, camera=dataclasses.replace(config.camera, width=160, height=120))
    bag, frames = tmp_path / "drive", tmp_path / "frames"
    simulate_recording(config, bag, progress=False, workers=1)
    export_ids = export_image_dataset(config, frames, every=3)  # the simulator's own export of the same drive
    model_path = tmp_path / "model.npz"
    assert main(["train-images", str(frames), "--out", str(model_path), "--ids", *export_ids, "--features", "colour,gray",
                 "--normalisation", "soil_balance", "--windows", "5", "--pixels-per-class", "60",
                 "--grid", "C=10;gamma_factor=1"]) == 0
    graph_frames = tmp_path / "graph_frames"
    assert main(["export-returns", "--bag", str(bag), str(graph_frames), "--model", str(model_path), "--every", "3"]) == 0
    dataset = ImageDataset.open(graph_frames)
    assert dataset.ids and set(dataset.ids) <= set(export_ids) and dataset.select("test") == dataset.ids
    returns = dataset.returns(dataset.ids[-1])
    rgb, truth = dataset.sample(dataset.ids[-1])
    assert rgb.shape == (120, 160, 3) and returns["u"].size > 100
    assert {SOIL, CROP} <= set(np.unique(returns["gt_label"]).tolist()) <= {SOIL, CROP, WEED, UNKNOWN}  # withered: UNKNOWN
    assert np.all((returns["u"] > -0.5) & (returns["u"] < 159.5) & (returns["v"] > -0.5) & (returns["v"] < 119.5))
    report = tmp_path / "report"
    assert main(["evaluate-images", str(graph_frames), "--model", str(model_path), "--report", str(report),
                 "--at-returns"]) == 0
    at = json.loads((report / "metrics.json").read_text())["at_returns"]
    # the graph's image and the returns' own pixels: the two differ only where the graph's bilinear colour of a
    # return is not its pixel's colour
    assert at["labels_equal_graph"] > 0.95 and at["graph"]["n_evaluated"] == at["image_tools"]["n_evaluated"] > 100
    assert at["annotation"]["accuracy"] > 0.7  # the label image mostly shows what the return hit
    # the returns added to the simulator's own export of the same drive: the same frame ids
    assert main(["export-returns", "--bag", str(bag), str(frames), "--model", str(model_path), "--every", "3",
                 "--returns-only"]) == 0
    assert {p.name for p in (frames / "returns").iterdir()} == {f"{i}_returns.npz" for i in dataset.ids}
    np.testing.assert_array_equal(ImageDataset.open(frames).returns(dataset.ids[-1])["u"], returns["u"])
    # the export writes the image the graph decodes from the recording (the Bayer mosaic demosaiced), not the render
    for image_id in dataset.ids:
        np.testing.assert_array_equal(read_rgb(frames / "images" / f"{image_id}_image.png"), dataset.image(image_id))
    rendered = tmp_path / "rendered"
    export_image_dataset(config, rendered, every=3, delivered=False)
    assert not np.array_equal(read_rgb(rendered / "images" / f"{dataset.ids[-1]}_image.png"), dataset.image(dataset.ids[-1]))
