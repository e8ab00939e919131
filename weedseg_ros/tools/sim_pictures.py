"""Pictures of the simulation for the documentation (``docs/sim_camera.png``, ``docs/sim_lidar_topview.png``).

    .venv/bin/python -m weedseg_ros.tools.sim_pictures [--out docs] [--preset boxwood]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from weedseg_ros.core.labels import CLASS_NAMES, NO_LABEL
from weedseg_ros.core.stages.overlay import class_colour_table
from weedseg_ros.graph import absolute
from weedseg_ros.sim.config import sim_config
from weedseg_ros.sim.simulator import Simulator
from weedseg_ros.tools.plots import pyplot

__all__ = ["save_pictures"]


def _colours(labels: np.ndarray) -> np.ndarray:
    """(N, 3) float RGB in [0, 1] of class codes (the class colours of core/labels.py)."""
    return class_colour_table()[labels] / 255.0


def save_pictures(out_dir: str | Path, preset: str = "boxwood", seed: int = 1, day: int = 1) -> list[Path]:
    """Render a camera frame (+ its label mask) and a lidar top view (10 sweeps in odom); returns the paths."""
    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sim = Simulator(sim_config(preset, "vlp16", seconds=10.0, seed=seed, day=day))
    frame = sim.camera_frame(40)
    fig, axes = plt.subplots(1, 2, figsize=(12.8, 4.9))
    axes[0].imshow(frame.image.rgb)
    axes[0].set_title(f"simulated camera ({preset}, seed {seed}, day {day}; raw published as bayer_rggb8)")
    mask = _colours(frame.image.label.reshape(-1)).reshape(frame.image.label.shape + (3,))
    axes[1].imshow(mask)
    axes[1].set_title(f"{absolute('label_image')}: soil brown, crop green, weed red, unknown yellow")
    for ax in axes:
        ax.axis("off")
    fig.tight_layout()
    camera_png = out / "sim_camera.png"
    fig.savefig(camera_png, dpi=100)
    plt.close(fig)

    points, labels = [], []
    for k in range(30, 40):
        scan = sim.lidar_frame(k)
        cloud = scan.cloud.reshape(-1)
        valid = np.isfinite(cloud["x"])
        pts = cloud[valid]
        T = sim.true_poses(sim.lidar_time(k) + pts["time"].astype(np.float64)) @ sim.T_base_lidar
        local = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float64)
        points.append(np.einsum("nij,nj->ni", T[:, :3, :3], local) + T[:, :3, 3])
        labels.append(pts["gt_label"])
    xyz, lab = np.concatenate(points), np.concatenate(labels)
    robot = sim.true_poses([sim.lidar_time(35)])[0, :3, 3]
    near = (np.abs(xyz[:, 0] - robot[0] - 2.0) < 3.5) & (np.abs(xyz[:, 1]) < 2.2)
    fig, axes = plt.subplots(2, 1, figsize=(10, 11))
    order = np.argsort(xyz[near, 2])
    sc = axes[0].scatter(xyz[near, 0][order], xyz[near, 1][order], c=xyz[near, 2][order], s=1.2, cmap="viridis",
                         vmin=-0.1, vmax=0.5)
    fig.colorbar(sc, ax=axes[0], label="z [m] (odom)", shrink=0.8)
    axes[0].set_title("VLP-16, 10 sweeps in odom with the true poses: height")
    axes[1].scatter(xyz[near, 0], xyz[near, 1], c=_colours(lab[near]), s=1.2)
    handles = [plt.Line2D([], [], marker="o", ls="", color=_colours(np.array([c]))[0], label=CLASS_NAMES[c])
               for c in CLASS_NAMES if c != NO_LABEL]
    axes[1].legend(handles=handles, loc="upper right")
    axes[1].set_title("ground truth gt_label")
    for ax in axes:
        ax.set_aspect("equal")
        ax.set_ylabel("y [m]")
        for px, py, r in sim.field.potholes:
            ax.add_patch(plt.Circle((px, py), r, fill=False, ls="--", color="k"))
    axes[1].set_xlabel("x [m] (along the row; dashed: pothole)")
    fig.tight_layout()
    top_png = out / "sim_lidar_topview.png"
    fig.savefig(top_png, dpi=100)
    plt.close(fig)
    return [camera_png, top_png]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs")
    parser.add_argument("--preset", default="boxwood")
    args = parser.parse_args()
    for path in save_pictures(args.out, args.preset):
        print(path)


if __name__ == "__main__":
    main()
