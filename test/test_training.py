"""Training helpers on synthetic feature tables: SVM / GMM / K-means, auto labels, tables, model export."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from weedseg_ros.core.features import FeatureConfig
from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.core.model_file import load_model, save_model
from weedseg_ros.errors import ConfigError, TrainingDataError
from weedseg_ros.tools.training import (
    FeatureTable,
    export_svm,
    fit_auto_labels,
    parse_grid,
    resolve_labels,
    cv_groups,
    stratified_subsample,
    track_blocks,
    train_gmm,
    train_kmeans,
    train_model,
    train_svm,
    trainable_mask,
)

NAMES = ("f_range_height", "f_range_curvature", "f_colour_tgi", "f_gray_mean")
CENTRES = {SOIL: [0.0, 0.0, 0.0, 0.0], CROP: [3.0, 0.0, 2.0, 0.0], WEED: [0.0, 3.0, 2.0, 1.0]}


def _blobs(rng: np.random.Generator, n: int, spread: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    y = rng.choice([SOIL, CROP, WEED], size=n, p=[0.6, 0.25, 0.15]).astype(np.uint8)
    X = np.array([CENTRES[int(c)] for c in y]) + rng.normal(0, spread, (n, 4))
    X[:, 3] = X[:, 3] * 50 + 100  # a badly scaled column
    return X.astype(np.float32), y


def _table(rng: np.random.Generator, n: int = 1200, frames: int = 4) -> FeatureTable:
    X, y = _blobs(rng, n)
    green = np.array([60, 160, 50])
    brown = np.array([120, 90, 60])
    rgb = np.where((y != SOIL)[:, None], green, brown) + rng.integers(-15, 16, (n, 3))
    return FeatureTable(
        X=X, feature_names=NAMES, gt_label=y, xyz=rng.uniform(0, 5, (n, 3)), frame=np.arange(n) % frames,
        rgb=np.clip(rgb, 0, 255), rgb_valid=np.ones(n, bool), feature_config=FeatureConfig(groups=("range",)),
    )


def test_svm_learns_separable_classes_and_reports_support_vectors():
    rng = np.random.default_rng(0)
    X, y = _blobs(rng, 1500)
    X[:20] = np.nan  # never trained on
    y[20:40] = UNKNOWN
    y[40:60] = NO_LABEL
    result = train_svm(X, y, parse_grid("C=1,10;gamma_factor=0.5,1"), cv=3, random_state=0)
    s = result.summary
    assert s["n_trainable"] == 1440 and s["n_train"] == 1440
    assert s["cv_score"] is not None and s["cv_score"] > 0.95
    assert s["best_params"]["C"] in (1.0, 10.0)
    assert 0 < s["support_vector_fraction"] < 0.2
    assert s["n_support_vectors"] == result.classifier.n_support_vectors
    X_test, y_test = _blobs(rng, 3000)
    labels, confidence = result.classifier.predict(X_test)
    assert np.mean(labels == y_test) > 0.97
    assert np.median(confidence) > 0.9
    assert set(np.unique(labels)) <= {SOIL, CROP, WEED}


def test_svm_without_grid_search_and_subsampling():
    rng = np.random.default_rng(1)
    X, y = _blobs(rng, 3000)
    result = train_svm(X, y, {"C": (10.0,), "gamma": (0.2,)}, cv=0, random_state=0, max_points=600)
    assert result.summary["cv_score"] is None
    assert result.summary["best_params"] == {"C": 10.0, "gamma": 0.2}
    assert result.summary["n_train"] <= 600 + 3
    assert result.classifier.gamma == pytest.approx(0.2)


def test_exported_binary_svm_matches_sklearn():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(800, 3))
    y = np.where(X[:, 0] + 0.3 * rng.normal(size=800) > 0, CROP, SOIL).astype(np.uint8)
    scaler = StandardScaler().fit(X)
    svc = SVC(C=1.0, gamma=0.5, decision_function_shape="ovo").fit(scaler.transform(X), y)
    model = export_svm(scaler, svc)
    X_test = rng.normal(size=(5000, 3))
    labels, _ = model.predict(X_test.astype(np.float32))
    assert np.mean(labels == svc.predict(scaler.transform(X_test))) >= 0.999
    scale_svc = SVC(gamma="scale").fit(scaler.transform(X), y)
    assert export_svm(scaler, scale_svc).gamma == pytest.approx(scale_svc._gamma)


def test_gmm_and_kmeans_map_components_to_majority_labels():
    rng = np.random.default_rng(3)
    X, y = _blobs(rng, 2000, spread=0.3)
    X_test, y_test = _blobs(rng, 2000, spread=0.3)
    gmm = train_gmm(X, y, n_components=3, random_state=0)
    assert sorted(gmm.summary["component_classes"]) == ["crop", "soil", "weed"]
    assert np.mean(gmm.classifier.predict(X_test)[0] == y_test) > 0.95
    diag = train_gmm(X, y, n_components=6, covariance_type="diag", random_state=0)
    assert np.mean(diag.classifier.predict(X_test)[0] == y_test) > 0.95
    km = train_kmeans(X, y, n_clusters=3, random_state=0)
    assert sorted(km.summary["centre_classes"]) == ["crop", "soil", "weed"]
    assert np.mean(km.classifier.predict(X_test)[0] == y_test) > 0.95
    with pytest.raises(ConfigError):
        train_gmm(X, y, covariance_type="tied")


def test_training_refuses_unusable_data():
    rng = np.random.default_rng(4)
    X, _ = _blobs(rng, 100)
    with pytest.raises(TrainingDataError, match="two classes"):
        train_svm(X, np.full(100, CROP, np.uint8))
    with pytest.raises(TrainingDataError, match="no trainable"):
        train_kmeans(X, np.full(100, NO_LABEL, np.uint8))
    with pytest.raises(TrainingDataError):
        trainable_mask(X, np.zeros(99, np.uint8))


def test_stratified_subsample_keeps_proportions_and_every_class():
    y = np.array([SOIL] * 9000 + [CROP] * 990 + [WEED] * 10)
    rows = stratified_subsample(y, 1000, random_state=0)
    counts = {c: int(np.sum(y[rows] == c)) for c in (SOIL, CROP, WEED)}
    assert counts[SOIL] == 900 and counts[CROP] == 99 and counts[WEED] == 2
    assert np.all(np.diff(rows) > 0)
    np.testing.assert_array_equal(stratified_subsample(y, None), np.arange(y.size))
    np.testing.assert_array_equal(stratified_subsample(y, 1000, 5), stratified_subsample(y, 1000, 5))


def test_parse_grid():
    assert parse_grid("C=1,10;gamma=0.1") == {"C": (1.0, 10.0), "gamma": (0.1,)}
    assert parse_grid("gamma_factor=2")["C"] == (1.0, 10.0, 100.0)
    assert "gamma_factor" in parse_grid(None)
    for bad in ("C=1,x", "nu=0.5", "C=-1", "gamma=0.1;gamma_factor=1", "C"):
        with pytest.raises(ConfigError):
            parse_grid(bad)


def test_auto_labels_separate_green_plants_from_brown_soil():
    rng = np.random.default_rng(5)
    table = _table(rng)
    labels = resolve_labels(table, "auto", random_state=0)
    plant = table.gt_label != SOIL
    assert set(np.unique(labels)) == {SOIL, CROP}
    assert np.mean((labels == CROP) == plant) > 0.97
    per_frame = fit_auto_labels(np.r_[rng.normal(0.3, 0.02, 50), rng.normal(-0.1, 0.02, 50), np.nan],
                                np.r_[rng.normal(0.4, 0.05, 50), rng.normal(-0.2, 0.05, 50), 0.0])
    assert np.all(per_frame[:50] == CROP) and np.all(per_frame[50:100] == SOIL) and per_frame[100] == NO_LABEL


def test_resolve_labels_from_gt_and_file(tmp_path):
    rng = np.random.default_rng(6)
    table = _table(rng, n=200)
    np.testing.assert_array_equal(resolve_labels(table, "gt"), table.gt_label)
    path = tmp_path / "labels.npy"
    np.save(path, np.full(200, WEED, np.uint8))
    assert np.all(resolve_labels(table, str(path)) == WEED)
    np.save(path, np.full(10, WEED, np.uint8))
    with pytest.raises(TrainingDataError):
        resolve_labels(table, str(path))
    np.save(path, np.full(200, 42, np.uint8))
    with pytest.raises(TrainingDataError, match="unknown class codes"):
        resolve_labels(table, str(path))
    with pytest.raises(TrainingDataError):
        resolve_labels(table, str(tmp_path / "missing.npy"))


def test_feature_table_checks_subsets_saves_and_concatenates(tmp_path):
    rng = np.random.default_rng(7)
    table = _table(rng, n=100)
    with pytest.raises(TrainingDataError):
        FeatureTable(X=np.zeros((5, 3)), feature_names=NAMES, gt_label=np.zeros(5), xyz=np.zeros((5, 3)),
                     frame=np.zeros(5))
    with pytest.raises(TrainingDataError):
        FeatureTable(X=np.zeros((5, 4)), feature_names=NAMES, gt_label=np.zeros(4), xyz=np.zeros((5, 3)),
                     frame=np.zeros(5))
    part = table.subset(table.frame == 1)
    assert part.n_points == 25 and np.all(part.frame == 1)
    colour_only = table.columns(table.group_names(["colour"]))
    assert colour_only.feature_names == ("f_colour_tgi",)
    np.testing.assert_array_equal(colour_only.X[:, 0], table.X[:, 2])
    with pytest.raises(TrainingDataError):
        table.columns(["f_hog_0"])
    loaded = FeatureTable.load(table.save(tmp_path / "table.npz"))
    np.testing.assert_array_equal(loaded.X, table.X)
    assert loaded.feature_names == NAMES and loaded.feature_config == table.feature_config
    np.testing.assert_array_equal(loaded.rgb, table.rgb)
    both = FeatureTable.concatenate([table, table])
    assert both.n_points == 200 and np.unique(both.frame).size == 8
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(TrainingDataError):
        FeatureTable.load(tmp_path / "junk.npz")


@pytest.mark.parametrize("kind", ["svm", "gmm", "kmeans"])
def test_train_model_bundles_and_round_trips_through_the_model_file(tmp_path, kind):
    rng = np.random.default_rng(8)
    table = _table(rng, n=900)
    model = train_model(table, table.gt_label, kind, grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0,
                        random_state=0)
    assert model.feature_names == NAMES
    assert model.feature_config["groups"] == ["range", "colour", "gray"]  # the groups of its feature names
    assert model.metadata["training"]["kind"] == kind and model.metadata["training"]["n_frames"] == 4
    loaded = load_model(save_model(tmp_path / f"{kind}.npz", model))
    X_test, y_test = _blobs(rng, 1000)
    labels, _ = loaded.classifier.predict(X_test)
    np.testing.assert_array_equal(labels, model.classifier.predict(X_test)[0])
    assert np.mean(labels == y_test) > 0.9
    with pytest.raises(ConfigError):
        train_model(table, table.gt_label, "forest")


def _field_scene(rng: np.random.Generator, n: int = 2500):
    """A tiny synthetic field seen from above: soil (brown, flat), crop (green, tall, smooth blobs),
    weed (yellow-green, low, grass-like stripes).  Pixel (u, v) = 40 px per metre over a 4 m x 3 m patch."""
    import cv2

    from weedseg_ros.core.colour import pack_rgb_float

    height, width = 120, 160
    label_image = np.full((height, width), SOIL, np.uint8)
    yy, xx = np.mgrid[0:height, 0:width]
    for cx, cy in rng.uniform([15, 15], [145, 105], (6, 2)):
        label_image[(xx - cx) ** 2 + (yy - cy) ** 2 < 9**2] = CROP
    for cx, cy in rng.uniform([10, 10], [150, 110], (8, 2)):
        patch = (np.abs(xx - cx) < 6) & (np.abs(yy - cy) < 6) & (label_image == SOIL)
        label_image[patch] = WEED
    noise = rng.normal(0, 12, (height, width, 3))
    colours = {SOIL: (120, 90, 60), CROP: (50, 150, 40), WEED: (110, 170, 50)}
    image = np.zeros((height, width, 3))
    for code, colour in colours.items():
        image[label_image == code] = colour
    stripes = 25 * np.sin(2 * np.pi * xx / 3.0)
    image[label_image == WEED] += stripes[label_image == WEED][:, None]
    image = np.clip(cv2.GaussianBlur(image + noise, (3, 3), 0), 0, 255).astype(np.uint8)
    u, v = rng.uniform(0, width - 1, n), rng.uniform(0, height - 1, n)
    truth = label_image[np.floor(v + 0.5).astype(int), np.floor(u + 0.5).astype(int)]
    z = np.where(truth == CROP, 0.25, np.where(truth == WEED, 0.06, 0.0)) + rng.normal(0, 0.01, n)
    dtype = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("rgb", "f4"), ("u", "f4"), ("v", "f4"),
             ("gt_label", "u1")]
    cloud = np.zeros(n, dtype)
    cloud["x"], cloud["y"], cloud["z"] = u / 40.0, v / 40.0, z
    cloud["intensity"] = np.where(truth == SOIL, 30, 60) + rng.normal(0, 5, n)
    cloud["u"], cloud["v"] = u, v
    cloud["rgb"] = pack_rgb_float(image[np.floor(v + 0.5).astype(int), np.floor(u + 0.5).astype(int)])
    cloud["gt_label"] = truth
    return cloud, image


def test_end_to_end_extract_train_save_load_predict(tmp_path):
    """FeatureExtractor -> FeatureTable -> SVM -> model file -> the numpy classifier on a new scene."""
    from weedseg_ros.core.features import FeatureExtractor, colour_histogram, features_from_cloud
    from weedseg_ros.core.model_file import check_features

    rng = np.random.default_rng(9)
    config = FeatureConfig(groups=("range", "colour", "gray", "lbp"), k_neighbours=8)
    train_cloud, train_image = _field_scene(rng)
    reference = colour_histogram([train_image])
    extractor = FeatureExtractor(config, reference)
    X = extractor.feature_matrix(train_cloud, train_image)
    table = FeatureTable(X=X, feature_names=extractor.feature_names, gt_label=train_cloud["gt_label"],
                         xyz=np.column_stack([train_cloud[a] for a in "xyz"]), frame=np.zeros(X.shape[0]),
                         colour_reference=reference, feature_config=config)
    model = train_model(table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0)
    loaded = load_model(save_model(tmp_path / "field.npz", model))
    test_cloud, test_image = _field_scene(np.random.default_rng(10))
    robot_extractor = FeatureExtractor(config, loaded.colour_reference)
    check_features(loaded, robot_extractor.feature_names)
    features = robot_extractor.extract(test_cloud, test_image)
    labels, _ = loaded.classifier.predict(features_from_cloud(features, loaded.feature_names))
    assert np.mean(labels == test_cloud["gt_label"]) > 0.9


def test_class_weight_spec_and_a_heavier_crop_weight_spares_the_crop():
    from weedseg_ros.core.labels import CROP, SOIL, WEED
    from weedseg_ros.errors import ConfigError
    from weedseg_ros.tools.training import parse_class_weight, train_svm

    assert parse_class_weight("balanced") == "balanced"
    assert parse_class_weight("soil=1,crop=5,weed=1") == {SOIL: 1.0, CROP: 5.0, WEED: 1.0}
    for bad in ("crop=0", "tree=1", "crop=x"):
        with pytest.raises(ConfigError):
            parse_class_weight(bad)
    # Crop and weed overlap in feature space: the crop weight moves the boundary into the weed class.
    rng = np.random.default_rng(4)
    X = np.vstack([rng.normal(0.0, 1.0, (600, 2)), rng.normal(1.2, 1.0, (600, 2)), rng.normal(6.0, 1.0, (300, 2))])
    y = np.repeat(np.array([CROP, WEED, SOIL], np.uint8), [600, 600, 300])
    crop_as_weed = {}
    for spec in ("balanced", "soil=1,crop=5,weed=1"):
        result = train_svm(X.astype(np.float32), y, {"C": (1.0,), "gamma": (0.5,)}, cv=0,
                           class_weight=parse_class_weight(spec))
        predicted, _ = result.classifier.predict(X[:600].astype(np.float32))
        crop_as_weed[spec] = np.mean(predicted == WEED)
    assert crop_as_weed["soil=1,crop=5,weed=1"] < 0.5 * crop_as_weed["balanced"]


def test_unknown_is_trained_only_when_asked_and_then_called_so():
    """Debris (UNKNOWN, e.g. withered foliage) with features of its own between crop and weed: by default it is never
    trained on and the model calls it crop or weed; trained (classes with UNKNOWN) the model calls it UNKNOWN and
    keeps the other classes; the SVM, GMM and K-means all take the classes; bad class lists are refused."""
    from weedseg_ros.tools.training import parse_classes

    rng = np.random.default_rng(8)
    X, y = _blobs(rng, 1500, spread=0.3)
    debris = rng.normal([1.5, 1.5, 2.0, 0.0], 0.3, (300, 4)).astype(np.float32)
    debris[:, 3] = debris[:, 3] * 50 + 100
    X_all, y_all = np.vstack([X, debris]), np.r_[y, np.full(300, UNKNOWN, np.uint8)]
    X_test, y_test = _blobs(rng, 600, spread=0.3)
    debris_test = debris + rng.normal(0, 0.05, debris.shape).astype(np.float32)
    grid = {"C": (10.0,), "gamma_factor": (1.0,)}
    default = train_svm(X_all, y_all, grid, cv=0)
    assert UNKNOWN not in default.classifier.classes.tolist()
    assert set(default.classifier.predict(debris_test)[0].tolist()) <= {SOIL, CROP, WEED}
    classes = parse_classes("soil,crop,weed,unknown")
    assert classes == (SOIL, CROP, WEED, UNKNOWN)
    with_debris = train_svm(X_all, y_all, grid, cv=0, classes=classes)
    assert with_debris.classifier.classes.tolist() == [SOIL, CROP, WEED, UNKNOWN]
    assert np.mean(with_debris.classifier.predict(debris_test)[0] == UNKNOWN) > 0.9
    assert np.mean(with_debris.classifier.predict(X_test)[0] == y_test) > 0.95
    for trainer, mapped in ((train_gmm, "component_classes"), (train_kmeans, "centre_classes")):
        assert "unknown" in trainer(X_all, y_all, 8, random_state=0, classes=classes).summary[mapped]
        assert "unknown" not in trainer(X_all, y_all, 8, random_state=0).summary[mapped]
    model = train_model(_table(rng), _table(rng).gt_label, "svm", grid=grid, cv=0, classes=(SOIL, CROP, WEED))
    assert model.classifier.classes.tolist() == [SOIL, CROP, WEED]
    for bad in ("soil", "soil,tree", "soil,crop,no_label"):
        with pytest.raises(ConfigError):
            parse_classes(bad)
    with pytest.raises(ConfigError):
        train_svm(X_all, y_all, grid, cv=0, classes=(SOIL, NO_LABEL))


def test_grid_search_folds_keep_a_points_copies_together_so_the_cv_score_is_not_memorisation():
    """Each physical point is in 10 consecutive frames (as in the integrated clouds) with a lasting offset of its
    own and a weak class signal.  Row-wise folds validate on copies of training rows; blocks along the track do
    not, and their CV score matches the accuracy on later, unseen frames."""
    rng = np.random.default_rng(0)
    n_points, features, lifetime, new_per_frame = 3000, 8, 10, 30
    y_point = rng.integers(0, 3, n_points)
    signal = np.zeros((n_points, features))
    signal[:, 0] = 0.35 * y_point
    offset = rng.normal(size=(n_points, features))
    birth = np.arange(n_points) // new_per_frame
    x_point = 0.04 * birth + rng.uniform(0.0, 0.3, n_points)  # 4 cm of travel per frame
    point = np.repeat(np.arange(n_points), lifetime)
    frame = (birth[:, None] + np.arange(lifetime)).reshape(-1)
    X = signal[point] + offset[point] + 0.05 * rng.normal(size=(point.size, features))
    y = y_point[point].astype(np.uint8)
    xyz = np.column_stack([x_point[point], np.zeros((point.size, 2))])
    train, later = frame < 60, frame >= 70
    grid = {"C": (1.0, 100.0), "gamma_factor": (0.3, 3.0)}
    scores = {}
    for name, groups in (("rows", None), ("blocks", track_blocks(xyz[train], 1.0))):
        result = train_svm(X[train], y[train], grid, cv=3, max_points=4000, groups=groups)
        predicted, _ = result.classifier.predict(X[later].astype(np.float32))
        recall = [np.mean(predicted[y[later] == c] == c) for c in range(3)]
        scores[name] = (result.summary["cv_score"], float(np.mean(recall)), result.summary["cv_grouped"])
    (row_cv, row_heldout, row_grouped), (block_cv, block_heldout, block_grouped) = scores["rows"], scores["blocks"]
    assert not row_grouped and block_grouped
    assert row_cv > row_heldout + 0.25  # memorisation: far above what unseen frames give
    assert abs(block_cv - block_heldout) < 0.1, scores


def test_cv_groups_follow_the_drive_whatever_its_direction_and_fall_back_when_too_few():
    rng = np.random.default_rng(2)
    n = 3000
    labels = rng.choice([SOIL, CROP, WEED], n).astype(np.uint8)
    frame = np.repeat(np.arange(100), n // 100)
    along = 0.04 * frame + rng.uniform(0.0, 0.3, n)  # 4 m of drive
    X = rng.normal(size=(n, 3)).astype(np.float32)

    def table(x, y):
        return FeatureTable(X=X, feature_names=("f_a", "f_b", "f_c"), gt_label=labels,
                            xyz=np.column_stack([x, y, np.zeros(n)]), frame=frame)

    for name, x, y in (("along x", along, rng.uniform(-1, 1, n)), ("along y", rng.uniform(-1, 1, n), along),
                       ("diagonal", along * 0.7, along * 0.7 + rng.uniform(-0.5, 0.5, n))):
        groups, how = cv_groups(table(x, y), labels, 3, 1.0)
        assert how == "track" and np.unique(groups).size >= 4, name
    standing = table(rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n))  # the robot did not move
    groups, how = cv_groups(standing, labels, 3, 1.0)
    assert how == "frames" and np.unique(groups).size == 5
    one_frame = dataclasses.replace(standing, frame=np.zeros(n, int))
    assert cv_groups(one_frame, labels, 3, 1.0) == (None, "rows")
    assert track_blocks(np.full((4, 3), np.nan), 1.0).tolist() == [0, 0, 0, 0]


def test_a_colour_only_model_stores_its_real_groups_so_an_extractor_rebuilt_from_it_fits():
    from weedseg_ros.core.features import COLOUR_NAMES, FeatureExtractor, feature_config_from_dict
    from weedseg_ros.core.model_file import check_features

    rng = np.random.default_rng(11)
    y = rng.choice([SOIL, CROP, WEED], size=600).astype(np.uint8)
    X = rng.normal(0, 0.3, (600, len(COLOUR_NAMES))) + y[:, None]
    names = tuple(f"f_colour_{n}" for n in COLOUR_NAMES)
    table = FeatureTable(X=X, feature_names=names, gt_label=y, xyz=np.zeros((600, 3)), frame=np.arange(600) % 6,
                         feature_config=FeatureConfig(groups=("colour", "texture")))
    for trained_on in (table, table.columns(names)):
        model = train_model(trained_on, y, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0)
        config = feature_config_from_dict(model.feature_config)
        assert config.resolved_groups == ("colour",)
        check_features(model, FeatureExtractor(config).feature_names, feature_config=config)


def test_cv_groups_of_image_data_are_the_images():
    rng = np.random.default_rng(12)
    table = _table(rng, n=900, frames=6)
    table = dataclasses.replace(table, xyz=np.zeros((900, 3), np.float32))  # pixels: no track to block
    groups, how = cv_groups(table, table.gt_label, 3, 1.0, by="image")
    assert how == "image" and np.array_equal(groups, table.frame)
    model = train_model(table, table.gt_label, "svm", grid=parse_grid("C=1,10;gamma_factor=1"), cv=3,
                        cv_grouping="image")
    assert model.metadata["training"]["cv_grouping"] == "image" and model.metadata["training"]["cv_grouped"]
    with pytest.raises(ConfigError):
        cv_groups(table, table.gt_label, 3, 1.0, by="pixels")


def test_the_grid_grows_past_an_edge_the_score_still_rises_towards_and_not_along_a_plateau():
    rng = np.random.default_rng(13)
    X, y = _blobs(rng, 900, spread=0.9)
    grown = train_svm(X, y, {"C": (0.01, 0.03), "gamma_factor": (1.0,)}, cv=3, grid_extensions=3).summary
    assert grown["grid_extensions"] == 2 and grown["grid"]["C"] == pytest.approx([0.01, 0.03, 0.09, 0.27])
    assert grown["best_params"]["C"] == pytest.approx(0.09) and grown["best_on_edge"] == []
    capped = train_svm(X, y, {"C": (0.01, 0.03), "gamma_factor": (1.0,)}, cv=3, grid_extensions=0).summary
    assert capped["grid"]["C"] == [0.01, 0.03] and capped["best_on_edge"] == ["C"]
    assert capped["cv_score"] < grown["cv_score"]
    X_easy, y_easy = _blobs(rng, 900, spread=0.2)
    flat = train_svm(X_easy, y_easy, {"C": (10.0, 100.0), "gamma_factor": (1.0,)}, cv=3, grid_extensions=2).summary
    assert flat["cv_score"] == 1.0 and flat["grid_extensions"] == 0  # a plateau up to the edge is not followed
    from weedseg_ros.tools.training import GRID_C_BOUNDS, _beyond_edge

    rising = {300.0: 0.8, 600.0: 0.9}.get
    assert _beyond_edge([300.0, 600.0], 600.0, rising, GRID_C_BOUNDS) == GRID_C_BOUNDS[1]  # 1200 -> capped
    assert _beyond_edge([300.0, 1000.0], 1000.0, {300.0: 0.8, 1000.0: 0.9}.get, GRID_C_BOUNDS) is None
    assert _beyond_edge([300.0, 600.0], 300.0, rising, GRID_C_BOUNDS) is None  # the lower edge scores worse
