"""The figures of the tools' reports (PNG, matplotlib's Agg backend, imported when a figure is drawn): the
confusion matrix, the classified top view, feature boxplots per class and the field map with its plants and
targets.  Classes are drawn in :data:`weedseg_ros.core.labels.CLASS_COLOURS`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from weedseg_ros.core.labels import CLASS_COLOURS, CLASS_NAMES, CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.tools.metrics import SCORED_CLASSES

__all__ = ["pyplot", "class_hex", "plot_confusion_matrix", "plot_top_view", "plot_feature_boxplots", "plot_map"]


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def class_hex(code: int) -> str:
    """The class colour of ``code`` as ``#rrggbb``."""
    return f"#{CLASS_COLOURS[code]:06x}"


def plot_confusion_matrix(metrics: Mapping[str, Any], path: str | Path) -> Path:
    """Confusion matrix (row-normalised colours, counts printed) as a PNG."""
    plt = pyplot()
    cm = np.asarray(metrics["confusion_matrix"], np.float64)
    share = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(5, 4))
    image = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for (i, j), value in np.ndenumerate(cm):
        ax.text(j, i, f"{int(value)}\n{share[i, j]:.1%}", ha="center", va="center",
                color="white" if share[i, j] > 0.5 else "black", fontsize=8)
    ax.set_xticks(range(cm.shape[1]), metrics["confusion_columns"])
    ax.set_yticks(range(cm.shape[0]), metrics["confusion_rows"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(f"accuracy {metrics['accuracy']:.3f}, MCC {metrics['mcc']:.3f}")
    fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_top_view(xyz: np.ndarray, labels: np.ndarray, path: str | Path, title: str = "classified field",
                  max_points: int = 200000, random_state: int = 0) -> Path:
    """Top view (x, y) of the points coloured by class."""
    plt = pyplot()
    xyz = np.asarray(xyz)
    labels = np.asarray(labels)
    if xyz.shape[0] > max_points:
        keep = np.sort(np.random.default_rng(random_state).choice(xyz.shape[0], max_points, replace=False))
        xyz, labels = xyz[keep], labels[keep]
    fig, ax = plt.subplots(figsize=(7, 5))
    for code in (SOIL, UNKNOWN, NO_LABEL, WEED, CROP):  # plants drawn last, on top
        rows = labels == code
        if rows.any():
            ax.scatter(xyz[rows, 0], xyz[rows, 1], s=1, c=class_hex(code), label=CLASS_NAMES.get(code, "no label"),
                       linewidths=0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(markerscale=8, loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_feature_boxplots(X: np.ndarray, feature_names: Sequence[str], y: np.ndarray, path: str | Path,
                          features: Sequence[str] | None = None, max_features: int = 12) -> Path:
    """Boxplots of features per true class (soil / crop / weed); default: the first ``max_features``."""
    plt = pyplot()
    names = list(features) if features is not None else list(feature_names)[:max_features]
    columns = [list(feature_names).index(n) for n in names]
    n_cols = min(4, max(1, len(names)))
    n_rows = int(np.ceil(len(names) / n_cols))
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(3.2 * n_cols, 2.6 * n_rows), squeeze=False)
    for ax, name, j in zip(axes.reshape(-1), names, columns):
        groups = [X[(y == code) & np.isfinite(X[:, j]), j] for code in SCORED_CLASSES]
        ax.boxplot(groups, showfliers=False, showmeans=True)
        ax.set_xticks(range(1, 4), [CLASS_NAMES[c] for c in SCORED_CLASSES])
        ax.set_title(name, fontsize=9)
    for ax in axes.reshape(-1)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def plot_map(path: str | Path, voxels: np.ndarray, plants: np.ndarray, crop_protection_radius: float,
             title: str = "field map") -> Path:
    """Top view: voxels in class colours (the top voxel of each column drawn last), plants and targets."""
    plt = pyplot()
    order = np.argsort(voxels["z"], kind="stable")
    v = voxels[order]
    extent = max(float(np.ptp(v["x"])) if v.size else 1.0, 1.0)
    fig, ax = plt.subplots(figsize=(min(4 + 3 * extent, 30), 5))
    colours = np.array([class_hex(int(c)) for c in range(4)] + [class_hex(NO_LABEL)])
    ax.scatter(v["x"], v["y"], s=1.5, c=colours[np.minimum(v["label"], 4)], marker="s", linewidths=0)
    for p in plants:
        colour = class_hex(int(p["label"]))
        ax.add_patch(plt.Circle((p["x"], p["y"]), float(p["radius"]), fill=False, color=colour, lw=0.8))
        if p["label"] == CROP and crop_protection_radius > 0:
            ax.add_patch(plt.Circle((p["x"], p["y"]), float(p["radius"]) + crop_protection_radius, fill=False,
                                    color=colour, lw=0.5, ls="--"))
        ax.annotate(str(int(p["id"])), (p["x"], p["y"]), fontsize=5, ha="center", va="bottom")
    targets = plants[plants["treatable"] != 0]
    ax.scatter(targets["x"], targets["y"], marker="x", s=30, c="black", linewidths=1.2, label="weed targets")
    handles = [plt.Line2D([], [], ls="", marker="s", color=class_hex(c), label=CLASS_NAMES[c]) for c in range(4)]
    ax.legend(handles=handles + [plt.Line2D([], [], ls="", marker="x", color="black", label="weed target")],
              loc="upper right", fontsize=7)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (odom)")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return Path(path)
