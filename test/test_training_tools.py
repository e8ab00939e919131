"""Evaluation metrics / plots / report, feature-group selection, and the train / evaluate / select CLIs."""

from __future__ import annotations

import dataclasses
import json
import sys
import types

import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import matthews_corrcoef as sk_mcc
from sklearn.metrics import precision_score, recall_score

from weedseg_ros.core.features import FeatureConfig
from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.core.model_file import load_model
from weedseg_ros.errors import ModelFileError, TrainingDataError
from weedseg_ros.tools import evaluate, select_features, train
from weedseg_ros.tools.evaluate import evaluate_table
from weedseg_ros.tools.metrics import classification_metrics, confusion_matrix, welch_t_tests
from weedseg_ros.tools.plots import plot_feature_boxplots, plot_top_view
from weedseg_ros.tools.select_features import iterative_selection, per_group_scores, split_train_test
from weedseg_ros.tools.training import FeatureTable, train_model

PNG = b"\x89PNG\r\n\x1a\n"
GROUPS = ("range", "colour", "gray")


def _table(rng: np.random.Generator, n: int = 900, frames: int = 6) -> FeatureTable:
    """Colour columns separate the classes, range columns weakly, gray columns not at all."""
    y = rng.choice([SOIL, CROP, WEED], n, p=[0.5, 0.3, 0.2]).astype(np.uint8)
    centre = {SOIL: 0.0, CROP: 1.0, WEED: 2.0}
    offset = np.array([centre[int(c)] for c in y])
    X = np.column_stack([
        offset * 0.4 + rng.normal(0, 0.5, n), rng.normal(0, 1, n),  # range: weak
        offset * 2.0 + rng.normal(0, 0.2, n), -offset + rng.normal(0, 0.2, n),  # colour: strong
        rng.normal(0, 1, n),  # gray: noise
    ]).astype(np.float32)
    names = ("f_range_height", "f_range_curvature", "f_colour_tgi", "f_colour_vari", "f_gray_mean")
    return FeatureTable(X=X, feature_names=names, gt_label=y, xyz=rng.uniform(0, 4, (n, 3)),
                        frame=np.repeat(np.arange(frames), -(-n // frames))[:n],
                        feature_config=FeatureConfig(groups=GROUPS))


# ------------------------------------------------------------------------------------------------ metrics


def test_metrics_by_hand():
    y_true = np.array([SOIL, SOIL, CROP, CROP, CROP, WEED, WEED, NO_LABEL, UNKNOWN])
    y_pred = np.array([SOIL, CROP, CROP, WEED, UNKNOWN, WEED, CROP, CROP, SOIL])
    cm = confusion_matrix(y_true, y_pred)
    np.testing.assert_array_equal(cm, [[1, 1, 0, 0], [0, 1, 1, 1], [0, 1, 1, 0]])
    m = classification_metrics(y_true, y_pred)
    assert m["n_evaluated"] == 7
    assert m["accuracy"] == pytest.approx(3 / 7)
    assert m["crop_to_weed_rate"] == pytest.approx(1 / 3)
    assert m["weed_to_crop_rate"] == pytest.approx(1 / 2)
    assert m["unknown_rate"] == pytest.approx(1 / 7)
    assert m["per_class"]["crop"]["precision"] == pytest.approx(1 / 3)
    assert m["per_class"]["crop"]["recall"] == pytest.approx(1 / 3)
    assert m["per_class"]["soil"]["precision"] == pytest.approx(1.0)
    with pytest.raises(TrainingDataError):
        classification_metrics(np.array([NO_LABEL]), np.array([SOIL]))


def test_metrics_match_sklearn():
    rng = np.random.default_rng(0)
    y_true = rng.choice([SOIL, CROP, WEED], 3000)
    y_pred = np.where(rng.random(3000) < 0.7, y_true, rng.choice([SOIL, CROP, WEED], 3000))
    m = classification_metrics(y_true, y_pred)
    assert m["mcc"] == pytest.approx(sk_mcc(y_true, y_pred), abs=1e-12)
    precision = precision_score(y_true, y_pred, labels=[SOIL, CROP, WEED], average=None)
    recall = recall_score(y_true, y_pred, labels=[SOIL, CROP, WEED], average=None)
    for i, name in enumerate(("soil", "crop", "weed")):
        assert m["per_class"][name]["precision"] == pytest.approx(precision[i])
        assert m["per_class"][name]["recall"] == pytest.approx(recall[i])
    # UNKNOWN predictions are errors: MCC treats them as a fourth predicted class
    y_unknown = y_pred.copy()
    y_unknown[:300] = UNKNOWN
    assert classification_metrics(y_true, y_unknown)["mcc"] == pytest.approx(sk_mcc(y_true, y_unknown), abs=1e-12)


def test_welch_t_tests_match_scipy():
    rng = np.random.default_rng(1)
    y = rng.choice([SOIL, CROP, WEED], 500)
    X = np.column_stack([rng.normal(0, 1, 500) + (y != SOIL) * 1.5, np.ones(500), rng.normal(0, 1, 500)])
    X[3, 2] = np.nan
    rows = welch_t_tests(X, ["f_a_x", "f_b_y", "f_c_z"], y)
    plant = y != SOIL
    expected = stats.ttest_ind(X[plant, 0], X[~plant, 0], equal_var=False)
    assert rows[0]["t"] == pytest.approx(expected.statistic) and rows[0]["p"] == pytest.approx(expected.pvalue)
    assert rows[0]["t"] > 10
    assert np.isnan(rows[1]["t"])  # constant feature: undefined
    keep = np.isfinite(X[:, 2])
    expected = stats.ttest_ind(X[plant & keep, 2], X[~plant & keep, 2], equal_var=False)
    assert rows[2]["t"] == pytest.approx(expected.statistic)


def test_plots_and_report(tmp_path):
    rng = np.random.default_rng(2)
    table = _table(rng)
    model = train_model(table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0)
    result = evaluate_table(model, table, tmp_path / "out")
    assert result["metrics"]["accuracy"] > 0.9
    for plot in result["plots"].values():
        assert open(plot, "rb").read(8) == PNG
    report = (tmp_path / "out" / "report.md").read_text()
    assert "MCC" in report and "crop -> weed" in report and "f_colour_tgi" in report
    assert "![confusion matrix](confusion_matrix.png)" in report
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["metrics"]["n_evaluated"] == table.n_points
    assert plot_top_view(table.xyz, table.gt_label, tmp_path / "top.png", max_points=100).stat().st_size > 0
    assert plot_feature_boxplots(table.X, table.feature_names, table.gt_label, tmp_path / "box.png").exists()
    with pytest.raises(ModelFileError):
        evaluate_table(model, table.columns(table.feature_names[:2]), tmp_path / "bad")
    assert "before the plant-object vote" in report  # says what it scores
    # The same feature names computed with other parameters, or from images matched to another reference.
    other = dataclasses.replace(table, feature_config=FeatureConfig(groups=GROUPS, k_neighbours=64))
    with pytest.raises(ModelFileError, match="k_neighbours"):
        evaluate_table(model, other, tmp_path / "bad")
    matched = dataclasses.replace(table, colour_reference=np.ones((3, 256)) / 256)
    with pytest.raises(ModelFileError, match="colour reference"):
        evaluate_table(model, matched, tmp_path / "bad")


# ---------------------------------------------------------------------------------------------- selection


def test_iterative_selection_is_greedy_on_a_known_score_table():
    """Marker columns identify the groups a scorer sees; scores are chosen so that the second group picked
    is not the second-best group alone (gray helps range more than colour does)."""
    names = ("f_range_a", "f_colour_a", "f_gray_a")
    n = 20
    X = np.tile(np.array([1.0, 2.0, 3.0], np.float32), (n, 1))
    table = FeatureTable(X=X, feature_names=names, gt_label=np.zeros(n, np.uint8), xyz=np.zeros((n, 3)),
                         frame=np.zeros(n))
    marker = {1.0: "range", 2.0: "colour", 3.0: "gray"}
    score_of = {frozenset({"range"}): 0.70, frozenset({"colour"}): 0.65, frozenset({"gray"}): 0.50,
                frozenset({"range", "colour"}): 0.75, frozenset({"range", "gray"}): 0.85,
                frozenset({"range", "colour", "gray"}): 0.80}
    calls = []

    def scorer(X_train, y_train, X_test, y_test):
        groups = frozenset(marker[float(v)] for v in X_train[0])
        calls.append(groups)
        return score_of[groups]

    rows = np.arange(n)
    per_group = per_group_scores(table, table.gt_label, scorer, rows, rows, GROUPS)
    assert per_group == {"range": 0.70, "colour": 0.65, "gray": 0.50}
    steps = iterative_selection(table, table.gt_label, scorer, rows, rows, GROUPS, per_group)
    assert [s["added"] for s in steps] == ["range", "gray", "colour"]
    assert [s["score"] for s in steps] == [0.70, 0.85, 0.80]
    assert steps[1]["candidates"] == {"colour": 0.75, "gray": 0.85}
    assert len(calls) == 3 + 2 + 1  # step 1 reused the per-group scores


def test_selection_with_the_svm_scorer_finds_the_informative_group():
    rng = np.random.default_rng(3)
    table = _table(rng, n=600)
    train_rows, test_rows = split_train_test(table.frame, table.gt_label)
    assert set(table.frame[train_rows]).isdisjoint(table.frame[test_rows])
    assert set(table.frame[train_rows]) == {0, 1} and set(table.frame[test_rows]) == {3, 4, 5}  # frame 2: the gap
    many = np.repeat(np.arange(100), 3)
    train_many, test_many = split_train_test(many, np.tile([SOIL, CROP, WEED], 100))
    assert many[train_many].max() == 39 and many[test_many].min() == 50  # 10 frames of gap (points shared)
    scorer = select_features.make_svm_scorer(10.0, 1.0, max_points=400)
    per_group = per_group_scores(table, table.gt_label, scorer, train_rows, test_rows, GROUPS)
    assert per_group["colour"] > 0.9 > per_group["range"] > per_group["gray"]
    steps = iterative_selection(table, table.gt_label, scorer, train_rows, test_rows, GROUPS, per_group)
    assert steps[0]["added"] == "colour" and len(steps) == 3


def test_split_falls_back_to_stratified_random_for_one_frame():
    labels = np.array([SOIL] * 60 + [CROP] * 30 + [NO_LABEL] * 10)
    train_rows, test_rows = split_train_test(np.zeros(100), labels, 0.5, random_state=0)
    assert len(set(train_rows) & set(test_rows)) == 0
    assert np.sum(labels[test_rows] == CROP) == 15 and np.sum(labels[test_rows] == SOIL) == 30
    assert not np.isin(np.arange(90, 100), np.concatenate([train_rows, test_rows])).any()


# ---------------------------------------------------------------------------------------------------- CLIs


def test_train_evaluate_select_command_lines_on_a_saved_table(tmp_path, capsys):
    rng = np.random.default_rng(4)
    table_path = _table(rng).save(tmp_path / "table.npz")
    model_path = tmp_path / "model.npz"
    code = train.main(["--table", str(table_path), "--labels", "gt", "--model", "svm", "--features",
                       "range,colour", "--out", str(model_path), "--cv", "2", "--grid", "C=1,10;gamma_factor=1",
                       "--max-points", "500"])
    assert code == 0
    model = load_model(model_path)
    assert model.feature_names == ("f_range_height", "f_range_curvature", "f_colour_tgi", "f_colour_vari")
    assert model.feature_config["groups"] == ["range", "colour"]
    assert model.metadata["training"]["cv_score"] > 0.8
    report = tmp_path / "eval" / "summary.md"
    assert evaluate.main(["--table", str(table_path), "--model", str(model_path), "--report", str(report)]) == 0
    assert report.exists() and (tmp_path / "eval" / "confusion_matrix.png").exists()
    out = tmp_path / "selection"
    assert select_features.main(["--table", str(table_path), "--groups", "range,colour,gray", "--out", str(out),
                                 "--max-points", "300"]) == 0
    assert (out / "selection.png").read_bytes()[:8] == PNG
    assert "| 1 | colour |" in (out / "selection.md").read_text()
    assert train.main(["--table", str(table_path), "--features", "hog", "--out", str(model_path)]) == 2
    assert "error" in capsys.readouterr().err


def test_train_from_bags_goes_through_the_runner_contract(tmp_path, monkeypatch):
    rng = np.random.default_rng(5)
    table = _table(rng, n=400)
    seen = {}

    def load_feature_table(bags, feature_config, colour_reference=None, max_frames=None, random_state=0,
                           param_files=None, namespace="/", remap=None):
        seen.update(bags=bags, config=feature_config, reference=colour_reference, max_frames=max_frames,
                    random_state=random_state, param_files=param_files, namespace=namespace, remap=remap)
        return table

    fake = types.ModuleType("weedseg_ros.tools.runner")
    fake.load_feature_table = load_feature_table
    monkeypatch.setitem(sys.modules, "weedseg_ros.tools.runner", fake)
    out = tmp_path / "m.npz"
    code = train.main(["--bag", "a", "--bag", "b", "--features", "range,colour,gray", "--model", "kmeans",
                       "--out", str(out), "--max-frames", "7", "--labels", "gt", "--random-state", "4"])
    assert code == 0
    assert seen["bags"] == ["a", "b"] and seen["max_frames"] == 7 and seen["random_state"] == 4
    assert seen["param_files"] is None  # the runner then takes the package's file + each recording's calibration
    assert seen["remap"] == {}
    assert seen["config"].resolved_groups == GROUPS
    assert load_model(out).kind == "kmeans"
    assert evaluate.main(["--bag", "c", "--model", str(out), "--report", str(tmp_path / "rep"),
                          "--params", "base.yaml", "robot.yaml"]) == 0
    assert seen["bags"] == ["c"] and seen["config"].groups == GROUPS
    assert seen["param_files"] == ["base.yaml", "robot.yaml"] and seen["namespace"] == "/"
    assert evaluate.main(["--bag", "c", "--model", str(out), "--report", str(tmp_path / "rep2"), "--namespace", "/robot1"]) == 0
    assert seen["namespace"] == "/robot1"


def test_train_from_bags_takes_texture_windows_in_mm_on_the_ground(tmp_path, monkeypatch):
    from weedseg_ros.tools.images import ground_pixel_mm, windows_from_mm

    table = _table(np.random.default_rng(6), n=300)
    seen = {}

    def load_feature_table(bags, feature_config, **kwargs):
        seen["config"] = feature_config
        return table

    def recording_focal_length(bag, namespace="/", remap=None):
        seen["focal_of"] = bag
        return 700.0

    fake = types.ModuleType("weedseg_ros.tools.runner")
    fake.load_feature_table = load_feature_table
    fake.recording_focal_length = recording_focal_length
    monkeypatch.setitem(sys.modules, "weedseg_ros.tools.runner", fake)
    out = tmp_path / "m.npz"
    args = ["--bag", "a", "--features", "range,colour,gray", "--model", "kmeans", "--out", str(out), "--labels", "gt"]
    assert train.main(args + ["--window-mm", "60", "--camera-height", "1.1", "--focal-length", "560"]) == 0
    expected = windows_from_mm((60.0,), ground_pixel_mm(1.1, 560.0))[0]
    assert expected == 31 and seen["config"].gray_window == seen["config"].laws_window == expected
    assert load_model(out).metadata["training"]["texture_window"]["window_px"] == expected
    assert "focal_of" not in seen
    assert train.main(args + ["--window-mm", "60", "--camera-height", "1.1"]) == 0  # f from the recording
    assert seen["focal_of"] == "a" and seen["config"].gray_window == windows_from_mm((60.0,), ground_pixel_mm(1.1, 700.0))[0]
    assert train.main(args + ["--window-mm", "60"]) == 2  # no camera height
    assert train.main(args) == 0 and seen["config"].gray_window == 15  # without --window-mm: the 15 px default
