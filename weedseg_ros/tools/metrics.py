"""Point-level classification figures shared by the evaluation tools: the confusion matrix, accuracy, MCC,
per-class precision / recall / F1, the crop -> weed and weed -> crop rates, and Welch t-tests of features.

Scored: points whose ground truth is SOIL, CROP or WEED (:data:`SCORED_CLASSES`); predictions may be any of
:data:`PREDICTED_CLASSES` (an UNKNOWN prediction counts as an error and is reported separately).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from weedseg_ros.core.labels import CLASS_NAMES, CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import TrainingDataError

__all__ = ["SCORED_CLASSES", "PREDICTED_CLASSES", "confusion_matrix", "matthews_corrcoef", "classification_metrics",
           "welch_t_tests"]

#: The true classes scored (the confusion matrix's rows).
SCORED_CLASSES = (SOIL, CROP, WEED)
#: The predictions counted (its columns).
PREDICTED_CLASSES = (SOIL, CROP, WEED, UNKNOWN)


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """(3, 4) int64 counts: rows true SOIL/CROP/WEED, columns predicted SOIL/CROP/WEED/UNKNOWN.

    Rows whose true label is not a scored class are left out."""
    y_true = np.asarray(y_true)
    y_pred = np.asarray(y_pred)
    if y_true.shape != y_pred.shape or y_true.ndim != 1:
        raise TrainingDataError(f"labels {y_true.shape} and predictions {y_pred.shape} differ")
    row = np.searchsorted(SCORED_CLASSES, y_true)
    col = np.searchsorted(PREDICTED_CLASSES, y_pred)
    scored = np.isin(y_true, SCORED_CLASSES) & np.isin(y_pred, PREDICTED_CLASSES)
    flat = row[scored] * len(PREDICTED_CLASSES) + col[scored]
    counts = np.bincount(flat, minlength=len(SCORED_CLASSES) * len(PREDICTED_CLASSES))
    return counts.reshape(len(SCORED_CLASSES), len(PREDICTED_CLASSES)).astype(np.int64)


def matthews_corrcoef(confusion: np.ndarray) -> float:
    """Multi-class MCC (Gorodkin's R_K) of a square confusion matrix; 0 when undefined."""
    c = np.asarray(confusion, np.float64)
    total = c.sum()
    correct = np.trace(c)
    true_sums, pred_sums = c.sum(axis=1), c.sum(axis=0)
    numerator = correct * total - true_sums @ pred_sums
    denominator = np.sqrt(total**2 - pred_sums @ pred_sums) * np.sqrt(total**2 - true_sums @ true_sums)
    return float(numerator / denominator) if denominator > 0 else 0.0


def _rate(numerator: float, denominator: float) -> float | None:
    return float(numerator / denominator) if denominator > 0 else None


def classification_metrics(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    """Accuracy, MCC, per-class precision / recall / F1, confusion matrix, crop->weed and weed->crop rates."""
    cm = confusion_matrix(y_true, y_pred)
    n = int(cm.sum())
    if n == 0:
        raise TrainingDataError("no points with ground truth SOIL/CROP/WEED to evaluate")
    # Square matrix for MCC: UNKNOWN predictions become a fourth predicted class with an empty true row.
    square = np.vstack([cm, np.zeros((1, cm.shape[1]), np.int64)])
    per_class = {}
    for i, code in enumerate(SCORED_CLASSES):
        tp = cm[i, i]
        precision = _rate(tp, cm[:, i].sum())
        recall = _rate(tp, cm[i].sum())
        if precision is None or recall is None:  # no prediction of / no true point of the class
            f1 = None
        else:
            f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        per_class[CLASS_NAMES[code]] = {
            "precision": precision, "recall": recall, "f1": f1, "support": int(cm[i].sum()),
        }
    crop, weed = SCORED_CLASSES.index(CROP), SCORED_CLASSES.index(WEED)
    return {
        "n_evaluated": n,
        "accuracy": float(np.trace(cm[:, :3]) / n),
        "mcc": matthews_corrcoef(square),
        "per_class": per_class,
        "confusion_matrix": cm.tolist(),
        "confusion_rows": [CLASS_NAMES[c] for c in SCORED_CLASSES],
        "confusion_columns": [CLASS_NAMES[c] for c in PREDICTED_CLASSES],
        "crop_to_weed_rate": _rate(cm[crop, weed], cm[crop].sum()),
        "weed_to_crop_rate": _rate(cm[weed, crop], cm[weed].sum()),
        "unknown_rate": float(cm[:, 3].sum() / n),
    }


def welch_t_tests(X: np.ndarray, feature_names: Sequence[str], y: np.ndarray) -> list[dict[str, Any]]:
    """Per feature: Welch's t statistic and p-value of plant (crop + weed) vs non-plant (soil), NaNs ignored."""
    from scipy import stats

    X = np.asarray(X, np.float64)
    y = np.asarray(y)
    if X.ndim != 2 or X.shape != (y.shape[0], len(feature_names)):
        raise TrainingDataError(f"X {X.shape} does not fit {y.shape} labels and {len(feature_names)} names")
    plant = np.isin(y, (CROP, WEED))
    soil = y == SOIL
    rows = []
    for j, name in enumerate(feature_names):  # a loop over features (tens), each test vectorised over points
        a, b = X[plant, j], X[soil, j]
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if a.size < 2 or b.size < 2 or (np.ptp(a) == 0 and np.ptp(b) == 0):
            t, p = float("nan"), float("nan")
        else:
            result = stats.ttest_ind(a, b, equal_var=False)
            t, p = float(result.statistic), float(result.pvalue)
        rows.append({
            "feature": name, "t": t, "p": p, "n_plant": int(a.size), "n_non_plant": int(b.size),
            "mean_plant": float(a.mean()) if a.size else float("nan"),
            "mean_non_plant": float(b.mean()) if b.size else float("nan"),
        })
    return rows
