"""Image datasets without ROS: the folder layout, annotation codes, colour normalisation on the soil,
the image-space plant-object vote and the pixel / region figures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_from_dict
from weedseg_ros.core.illumination import apply_lut, normalisation_lut, reference_histogram, vegetation_mask
from weedseg_ros.core.image_dataset import (
    ImageDataset,
    component_vote_image,
    decode_annotation,
    encode_annotation,
    pixel_cloud,
    write_sample,
)
from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import ConfigError, TrainingDataError
from weedseg_ros.tools.images import ground_pixel_mm, region_metrics, vegetation_metrics, windows_from_mm

SOIL_RGB = np.array([125, 95, 70], np.float64)
PLANT_RGB = np.array([70, 150, 50], np.float64)


def _field(rng: np.random.Generator, cover: float, cast=(1.0, 1.0, 1.0), size=(120, 160)) -> tuple[np.ndarray, np.ndarray]:
    """Textured soil with one square plant patch covering ``cover`` of the image, under a colour ``cast``."""
    height, width = size
    rgb = SOIL_RGB + rng.normal(0, 8, (height, width, 1))
    labels = np.zeros(size, np.uint8)
    side = int(round(np.sqrt(cover * height * width)))
    labels[:side, :side] = CROP
    rgb[labels == CROP] = PLANT_RGB + rng.normal(0, 4, (int((labels == CROP).sum()), 1))
    return np.clip(rgb * np.asarray(cast), 0, 255).astype(np.uint8), labels


def test_annotations_decode_from_the_colour_code_and_index_pngs_and_encode_back():
    labels = np.array([[SOIL, CROP], [WEED, NO_LABEL]], np.uint8)
    colour = encode_annotation(labels)
    assert colour[0, 1].tolist() == [0, 255, 0] and colour[1, 0].tolist() == [255, 0, 0]
    assert np.array_equal(decode_annotation(colour), labels)
    assert decode_annotation(encode_annotation(np.array([[UNKNOWN]], np.uint8)))[0, 0] == NO_LABEL
    index = np.array([[0, 1, 2, 7]], np.uint8)
    assert decode_annotation(index).tolist() == [[SOIL, CROP, WEED, NO_LABEL]]
    near = np.array([[[3, 250, 2], [240, 10, 5], [200, 200, 0]]], np.uint8)  # JPEG-ish, and yellow = no class
    assert decode_annotation(near).tolist() == [[CROP, WEED, NO_LABEL]]


def test_the_folder_layout_split_ids_masks_and_index_annotations(tmp_path):
    rng = np.random.default_rng(0)
    for i in (1, 2, 3):
        rgb, labels = _field(rng, 0.1, size=(20, 30))
        write_sample(tmp_path, f"{i:03d}", rgb, labels)
    (tmp_path / "train_test_split.yaml").write_text("train: [1, 2]\ntest: [3]\n")
    index = np.zeros((20, 30), np.uint8)
    index[5:8, 5:8] = WEED
    cv2.imwrite(str(tmp_path / "annotations" / "003_annotation.png"), index)
    dataset = ImageDataset.open(tmp_path)
    assert dataset.ids == ("001", "002", "003")
    assert dataset.select("train") == ("001", "002") and dataset.select("test") == ("003",)
    assert dataset.select("test", ids=["2"]) == ("002",)
    rgb, labels = dataset.sample("003")
    assert rgb.shape == (20, 30, 3) and labels.dtype == np.uint8
    # the mask (from 003's first annotation) says vegetation where the index annotation says soil: no label
    assert np.all(labels[:6, :6][index[:6, :6] == SOIL] == NO_LABEL)
    assert np.all(labels[5:8, 5:8][dataset.mask("003")[5:8, 5:8]] == WEED)
    with pytest.raises(TrainingDataError):
        dataset.select(ids=["9"])
    with pytest.raises(TrainingDataError):
        ImageDataset.open(tmp_path / "nowhere")


def test_vegetation_is_found_by_exg_and_otsu_whatever_the_cover():
    rng = np.random.default_rng(1)
    for cover in (0.02, 0.2, 0.6):
        rgb, labels = _field(rng, cover)
        assert np.mean(vegetation_mask(rgb) == (labels == CROP)) > 0.99
    bare = _field(rng, 0.0)[0]
    assert vegetation_mask(bare).mean() < 0.01


@pytest.mark.parametrize("normalisation, tolerance", [("soil_balance", 0.01), ("soil_histogram", 0.05)])
def test_soil_normalisation_keeps_the_plants_colour_when_the_cover_changes(normalisation, tolerance):
    rng = np.random.default_rng(2)
    reference_image = _field(rng, 0.1)[0]
    cast = (1.15, 0.95, 0.8)  # an evening light on every test image
    sparse, dense = _field(rng, 0.02, cast), _field(rng, 0.3, cast)

    def plant_exg(config: FeatureConfig) -> list[float]:
        reference = FeatureExtractor.compute_colour_reference([reference_image], config.normalisation)
        extractor = FeatureExtractor(config, reference)
        out = []
        for rgb, labels in (sparse, dense):
            rows, cols = np.nonzero(labels == CROP)
            out.append(float(np.mean(extractor.feature_matrix(pixel_cloud(rows, cols), rgb)[:, 3])))
        return out

    soil_based = plant_exg(FeatureConfig(groups=("colour",), normalisation=normalisation))
    whole = plant_exg(FeatureConfig(groups=("colour",), normalisation="histogram"))
    true_exg = (2 * PLANT_RGB[1] - PLANT_RGB[0] - PLANT_RGB[2]) / PLANT_RGB.sum()
    assert abs(soil_based[0] - soil_based[1]) < tolerance  # the soil histogram's linear tails are noisier
    assert abs(whole[0] - whole[1]) > 0.3, whole
    assert abs(soil_based[0] - true_exg) < 2 * tolerance  # and the cast is taken out


def test_the_default_normalisation_is_on_the_soil_and_old_models_keep_whole_image_matching():
    assert FeatureConfig().normalisation == "soil_balance"
    old = {k: v for k, v in {"groups": ["colour"], "histogram_matching": True}.items()}
    assert feature_config_from_dict(old).normalisation == "histogram"
    rgb = _field(np.random.default_rng(3), 0.1)[0]
    reference = reference_histogram([rgb], "soil_balance")
    assert np.array_equal(normalisation_lut(rgb, reference, "soil_balance")[:, 100], [100, 100, 100])
    with pytest.raises(ConfigError):
        FeatureConfig(normalisation="gray_world")


def test_component_vote_in_image_space_gives_each_connected_plant_its_majority():
    labels = np.zeros((10, 12), np.uint8)
    labels[1:5, 1:5] = CROP
    labels[2, 2] = WEED  # a weed-looking pixel inside a crop plant
    labels[6:9, 8:11] = WEED  # a weed apart
    labels[6, 8] = CROP
    confidence = np.full(labels.shape, 0.8, np.float32)
    voted, conf = component_vote_image(labels, confidence)
    assert np.all(voted[1:5, 1:5] == CROP) and np.all(voted[6:9, 8:11] == WEED)
    assert np.all(voted[labels == SOIL] == SOIL)
    assert conf[2, 2] == pytest.approx(15 / 16) and conf[7, 9] == pytest.approx(8 / 9)


def test_pixel_and_region_figures():
    truth = np.zeros((10, 10), np.uint8)
    truth[1:4, 1:4] = CROP
    truth[6:9, 6:9] = WEED
    predicted = truth.copy()
    predicted[1, 1] = WEED
    predicted[6:9, 6:8] = CROP  # the weed plant mostly called crop
    figures = vegetation_metrics(truth, predicted)
    assert figures["vegetation_soil_accuracy"] == 1.0
    assert figures["crop_weed_accuracy"] == pytest.approx(11 / 18) and figures["all_weed_baseline"] == 0.5
    regions = region_metrics([truth], [predicted])
    assert regions["crop_regions"] == 1 and regions["weed_regions"] == 1
    assert regions["region_accuracy"] == 0.5 and regions["weed_regions_called_crop"] == 1


def test_pixel_size_aware_windows():
    assert ground_pixel_mm(1.0, 500.0) == pytest.approx(2.0)
    assert windows_from_mm((30, 60, 120), 2.0) == (15, 31, 61)
    assert windows_from_mm((1, 1000), 2.0) == (5, 127)
    with pytest.raises(ConfigError):
        ground_pixel_mm(0.0, 500.0)
    from argparse import Namespace

    from weedseg_ros.tools.train_images import candidate_windows

    given = dict(windows=None, window_mm=None, camera_height=None, focal_length=None)
    assert candidate_windows(Namespace(**given)) == ((15, 31, 61), "default")
    camera = {"camera_height_m": 0.5, "focal_length_px": 500.0}  # 1 mm per pixel
    assert candidate_windows(Namespace(**given), camera)[0] == (31, 61, 121)
    assert candidate_windows(Namespace(**dict(given, window_mm="10,20", camera_height=1.0)), camera)[0] == (5, 11)
    assert candidate_windows(Namespace(**dict(given, windows="7,9")), camera) == ((7, 9), "--windows")
    with pytest.raises(ConfigError):
        candidate_windows(Namespace(**dict(given, window_mm="30")))


def test_a_camera_file_gives_the_pixel_size(tmp_path):
    rgb, labels = _field(np.random.default_rng(4), 0.1, size=(20, 30))
    write_sample(tmp_path, "001", rgb, labels)
    assert ImageDataset.open(tmp_path).camera is None
    (tmp_path / "camera.yaml").write_text("camera_height_m: 1.1\nfocal_length_px: 560\n")
    assert ImageDataset.open(tmp_path).camera == {"camera_height_m": 1.1, "focal_length_px": 560.0}
    (tmp_path / "camera.yaml").write_text("camera_height_m: -1\nfocal_length_px: 560\n")
    with pytest.raises(TrainingDataError):
        ImageDataset.open(tmp_path)


def test_apply_lut_maps_each_channel_of_an_image_or_a_colour_list_through_its_table():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    lut = rng.integers(0, 256, (3, 256), dtype=np.uint8)
    expected = np.stack([lut[c][image[..., c]] for c in range(3)], axis=2)
    np.testing.assert_array_equal(apply_lut(image, lut), expected)
    colours = image.reshape(-1, 3)[::7]
    np.testing.assert_array_equal(apply_lut(colours, lut), expected.reshape(-1, 3)[::7])
    assert apply_lut(colours[:0], lut).shape == (0, 3)
    np.testing.assert_array_equal(apply_lut(image[:, ::2], lut), expected[:, ::2])  # a strided view
