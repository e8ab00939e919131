"""Safe model file: round trip, and refusal of everything that is not a valid weedseg_ros model."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from weedseg_ros.core.classifier import GmmClassifier, KMeansClassifier, SvmClassifier
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.core.model_file import (
    FORMAT_VERSION,
    TrainedModel,
    check_features,
    check_fingerprint,
    feature_fingerprint,
    load_model,
    save_model,
)
from weedseg_ros.errors import ModelFileError

CODES = np.array([SOIL, CROP, WEED], np.uint8)
NAMES = ("f_range_height", "f_colour_tgi", "f_gray_mean")


def _svm() -> SvmClassifier:
    rng = np.random.default_rng(0)
    return SvmClassifier(
        rng.normal(size=(7, 3)), rng.normal(size=(2, 7)), rng.normal(size=3), np.array([2, 3, 2]), 0.4, CODES,
        scaler_mean=np.array([0.1, 0.2, 0.3]), scaler_scale=np.array([1.0, 2.0, 3.0]),
    )


def _model(classifier=None) -> TrainedModel:
    reference = np.full((3, 256), 1.0 / 256)
    return TrainedModel(
        classifier=classifier if classifier is not None else _svm(),
        feature_names=NAMES,
        feature_config={"groups": ["range", "colour", "gray"], "k_neighbours": 16},
        colour_reference=reference,
        metadata={"training": {"support_vector_fraction": 0.064, "n_train": np.int64(100)}},
    )


def _rewrite(path, source, changes: dict, drop: tuple = ()) -> None:
    """Copy ``source`` npz to ``path`` with arrays replaced/added (``changes``) or removed (``drop``)."""
    with np.load(source, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files if k not in drop}
    arrays.update(changes)
    np.savez(path, **arrays)


def _header(path) -> dict:
    with np.load(path, allow_pickle=False) as npz:
        return json.loads(npz["__meta__"].tobytes().decode())


def test_round_trip_every_kind(tmp_path):
    X = np.random.default_rng(1).normal(size=(200, 3)).astype(np.float32)
    classifiers = [
        _svm(),
        GmmClassifier(np.array([0.3, 0.7]), np.array([[0.0, 0, 0], [1, 1, 1]]),
                      np.stack([np.eye(3), 2 * np.eye(3)]), "full", np.array([SOIL, CROP], np.uint8)),
        GmmClassifier(np.array([0.3, 0.7]), np.array([[0.0, 0, 0], [1, 1, 1]]), np.ones((2, 3)), "diag",
                      np.array([SOIL, WEED], np.uint8)),
        KMeansClassifier(np.array([[0.0, 0, 0], [1, 1, 1]]), np.array([CROP, WEED], np.uint8)),
    ]
    for i, classifier in enumerate(classifiers):
        path = save_model(tmp_path / f"m{i}.npz", _model(classifier), {"note": "test"})
        loaded = load_model(path)
        assert loaded.kind == classifier.kind
        assert loaded.feature_names == NAMES
        assert loaded.feature_config["k_neighbours"] == 16
        assert loaded.metadata["note"] == "test"
        assert loaded.metadata["training"]["n_train"] == 100
        assert "numpy" in loaded.metadata["library_versions"]
        np.testing.assert_allclose(loaded.colour_reference, 1.0 / 256)
        for a, b in zip(loaded.classifier.predict(X), classifier.predict(X)):
            np.testing.assert_array_equal(a, b)
    assert _header(tmp_path / "m0.npz")["format_version"] == FORMAT_VERSION
    assert _header(tmp_path / "m0.npz")["class_names"] == ["soil", "crop", "weed"]


def test_truncated_and_garbage_files_are_refused(tmp_path):
    path = save_model(tmp_path / "m.npz", _model())
    data = path.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 30):
        truncated = tmp_path / f"cut{cut}.npz"
        truncated.write_bytes(data[:cut])
        with pytest.raises(ModelFileError):
            load_model(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all" * 10)
    with pytest.raises(ModelFileError):
        load_model(garbage)
    with pytest.raises(ModelFileError, match="does not exist"):
        load_model(tmp_path / "missing.npz")


def test_corrupt_json_and_wrong_version_are_refused(tmp_path):
    path = save_model(tmp_path / "m.npz", _model())
    bad_json = tmp_path / "bad_json.npz"
    _rewrite(bad_json, path, {"__meta__": np.frombuffer(b'{"format": "weedseg_ros.model", ', np.uint8)})
    with pytest.raises(ModelFileError, match="JSON"):
        load_model(bad_json)
    header = _header(path)
    header["format_version"] = FORMAT_VERSION + 1
    future = tmp_path / "future.npz"
    _rewrite(future, path, {"__meta__": np.frombuffer(json.dumps(header).encode(), np.uint8)})
    with pytest.raises(ModelFileError, match="version"):
        load_model(future)
    no_header = tmp_path / "no_header.npz"
    _rewrite(no_header, path, {}, drop=("__meta__",))
    with pytest.raises(ModelFileError, match="header"):
        load_model(no_header)


def test_missing_and_inconsistent_arrays_are_refused(tmp_path):
    path = save_model(tmp_path / "m.npz", _model())
    missing = tmp_path / "missing.npz"
    _rewrite(missing, path, {}, drop=("clf/dual_coef",))
    with pytest.raises(ModelFileError, match="dual_coef"):
        load_model(missing)
    bad_shape = tmp_path / "shape.npz"
    _rewrite(bad_shape, path, {"clf/intercept": np.zeros(5)})
    with pytest.raises(ModelFileError, match="inconsistent"):
        load_model(bad_shape)
    header = _header(path)
    header["feature_names"] = ["only_one"]
    names = tmp_path / "names.npz"
    _rewrite(names, path, {"__meta__": np.frombuffer(json.dumps(header).encode(), np.uint8)})
    with pytest.raises(ModelFileError, match="feature names"):
        load_model(names)
    no_ref = tmp_path / "no_ref.npz"
    _rewrite(no_ref, path, {}, drop=("colour_reference",))
    with pytest.raises(ModelFileError, match="colour_reference"):
        load_model(no_ref)


def test_pickled_object_arrays_are_refused_without_unpickling(tmp_path):
    path = save_model(tmp_path / "m.npz", _model())
    evil = tmp_path / "evil.npz"
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["clf/support_vectors"] = np.array([{"payload": 1}, None], dtype=object)
    np.savez(evil, **arrays)  # np.savez pickles object arrays
    with pytest.raises(ModelFileError, match="object"):
        load_model(evil)
    strings = tmp_path / "strings.npz"
    _rewrite(strings, path, {"clf/gamma": np.array("0.4")})
    with pytest.raises(ModelFileError):
        load_model(strings)


def test_zip_with_corrupted_member_is_refused(tmp_path):
    path = save_model(tmp_path / "m.npz", _model())
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("clf/support_vectors.npy")
    name_len, extra_len = np.frombuffer(bytes(data[info.header_offset + 26 : info.header_offset + 30]), "<u2")
    start = info.header_offset + 30 + int(name_len) + int(extra_len) + info.compress_size // 2
    data[start : start + 4] = bytes(255 - b for b in data[start : start + 4])
    flipped = tmp_path / "flipped.npz"
    flipped.write_bytes(bytes(data))
    with pytest.raises(ModelFileError):
        load_model(flipped)


def test_check_features_names_the_difference():
    model = _model()
    check_features(model, list(NAMES))
    with pytest.raises(ModelFileError, match="missing.*f_gray_mean"):
        check_features(model, NAMES[:2])
    with pytest.raises(ModelFileError, match="unexpected.*f_hog_0"):
        check_features(model, NAMES + ("f_hog_0",))
    with pytest.raises(ModelFileError, match="order differs from position 0"):
        check_features(model, (NAMES[1], NAMES[0], NAMES[2]))


def test_trained_model_validates_itself():
    with pytest.raises(ModelFileError):
        TrainedModel(classifier=_svm(), feature_names=("a", "b"))
    with pytest.raises(ModelFileError):
        TrainedModel(classifier=_svm(), feature_names=("a", "a", "b"))
    with pytest.raises(ModelFileError):
        TrainedModel(classifier=_svm(), feature_names=NAMES, colour_reference=np.ones((3, 10)))
    with pytest.raises(ModelFileError):
        save_model("/tmp/never.npz", _svm())  # a bare classifier is not a TrainedModel


def test_check_features_compares_feature_parameters_when_given():
    from weedseg_ros.core.features import FeatureConfig, feature_config_to_dict

    trained_with = FeatureConfig(groups=("range", "gray"), gray_window=15)
    model = TrainedModel(classifier=_svm(), feature_names=NAMES, feature_config=feature_config_to_dict(trained_with))
    check_features(model, NAMES, feature_config=trained_with)
    check_features(model, NAMES, feature_config=FeatureConfig(groups=("range", "texture"), gray_window=15))
    with pytest.raises(ModelFileError, match=r"gray_window=21 \(model: 15\)"):
        check_features(model, NAMES, feature_config=FeatureConfig(groups=("range", "gray"), gray_window=21))
    with pytest.raises(ModelFileError, match="k_neighbours"):
        check_features(model, NAMES, feature_config={"k_neighbours": 8})
    check_features(_model(), NAMES, feature_config=trained_with)  # model records only groups/k: k=16 agrees


def test_the_extractors_feature_description_is_checked_against_the_model():
    from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_to_dict

    config = FeatureConfig(groups=("range", "colour"))
    names = FeatureExtractor(config).feature_names
    reference = np.full((3, 256), 1.0 / 256)
    model = TrainedModel(classifier=KMeansClassifier(np.zeros((2, len(names))), np.array([SOIL, CROP], np.uint8)),
                         feature_names=names,
                         feature_config=feature_config_to_dict(config), colour_reference=reference)
    same = json.loads(json.dumps(feature_fingerprint(names, config, reference)))  # as it travels
    check_fingerprint(model, same)
    with pytest.raises(ModelFileError, match="k_neighbours"):
        check_fingerprint(model, feature_fingerprint(names, FeatureConfig(groups=("range", "colour"), k_neighbours=64),
                                                     reference))
    with pytest.raises(ModelFileError, match="colour reference"):
        check_fingerprint(model, feature_fingerprint(names, config, None))
    unmatched = FeatureConfig(groups=("range", "colour"), normalisation="none")  # the reference is not used
    unmatched_model = TrainedModel(classifier=model.classifier, feature_names=names,
                                   feature_config=feature_config_to_dict(unmatched), colour_reference=reference)
    check_fingerprint(unmatched_model, feature_fingerprint(names, unmatched, None))
    with pytest.raises(ModelFileError, match="missing"):
        check_fingerprint(model, feature_fingerprint(names[:-1], config, reference))
    with pytest.raises(ModelFileError, match="feature description"):
        check_fingerprint(model, {"format": "something else"})


def test_the_model_file_owns_the_feature_settings(tmp_path):
    from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_to_dict
    from weedseg_ros.core.model_file import model_feature_config

    config = FeatureConfig(groups=("range", "gray"), gray_window=15, k_neighbours=8)
    names = FeatureExtractor(config).feature_names
    model = TrainedModel(classifier=KMeansClassifier(np.zeros((2, len(names))), np.array([SOIL, CROP], np.uint8)),
                         feature_names=names, feature_config=feature_config_to_dict(config))
    assert model_feature_config(load_model(save_model(tmp_path / "m.npz", model))) == config  # through the file
    with pytest.raises(ModelFileError, match="records no feature settings"):
        model_feature_config(TrainedModel(classifier=model.classifier, feature_names=names))
    with pytest.raises(ModelFileError, match="no FeatureConfig"):
        model_feature_config(TrainedModel(classifier=model.classifier, feature_names=names,
                                          feature_config={**model.feature_config, "window": 3}))
    with pytest.raises(ModelFileError, match="do not match the model"):  # settings that give other features
        model_feature_config(TrainedModel(classifier=model.classifier, feature_names=names,
                                          feature_config={**model.feature_config, "groups": ["range"]}))


@pytest.mark.parametrize("recorded, normalisation", [
    ({"histogram_matching": False, "normalisation": "soil_balance"}, "none"),  # the switch off wins
    ({"histogram_matching": True, "normalisation": "soil_histogram"}, "soil_histogram"),
    ({"histogram_matching": True}, "histogram"),  # recorded before there was a choice
    ({"histogram_matching": False}, "none"),
])
def test_models_that_stored_the_histogram_matching_switch_load_as_one_normalisation(tmp_path, recorded, normalisation):
    from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_to_dict
    from weedseg_ros.core.model_file import check_colour_reference, feature_fingerprint, model_feature_config

    config = FeatureConfig(groups=("colour",))
    names = FeatureExtractor(config).feature_names
    stored = {k: v for k, v in feature_config_to_dict(config).items() if k != "normalisation"} | recorded
    reference = np.full((3, 256), 1.0 / 256)
    model = TrainedModel(classifier=KMeansClassifier(np.zeros((2, len(names))), np.array([SOIL, CROP], np.uint8)),
                         feature_names=names, feature_config=stored, colour_reference=reference)
    loaded = load_model(save_model(tmp_path / "old.npz", model))
    assert "histogram_matching" not in loaded.feature_config  # one switch, also when saved again
    built = model_feature_config(loaded)
    assert built.normalisation == normalisation
    assert FeatureExtractor(built, loaded.colour_reference).matching_active == (normalisation != "none")
    check_features(model, names, feature_config=built)  # the old record and today's config are the same features
    check_fingerprint(loaded, feature_fingerprint(names, built, reference))
    if normalisation == "none":  # no normalisation: the reference does not matter
        check_colour_reference(model, names, stored, None)
    else:
        with pytest.raises(ModelFileError, match="colour reference"):
            check_colour_reference(model, names, stored, None)
