"""``weedseg_ros export-map BAG --model M --out DIR``: the fused field map of a recording, for viewers and GIS.

The offline runner (the nodes' stages and the plant mapper's core) maps the whole recording (nothing is
forgotten: ``tools.plants.WHOLE_DRIVE``) and writes into ``DIR``:

* ``map.ply`` (binary little-endian: x, y, z float32, red, green, blue uchar in the class colours, label uchar,
  confidence float32, n_obs uint32) and ``map.pcd`` (PCL binary: x, y, z, rgb packed float, label, confidence,
  n_obs), voxel centres in odom;
* ``top_view.png``: the map from above in class colours with every plant's last state (circle of its
  radius and id) and the weed targets (crosses), crop protection zones dashed;
* ``plants.csv``: the plants' last states (the ``/weedseg/plants`` fields).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from weedseg_ros.core.colour import pack_rgb_float
from weedseg_ros.core.plant_map import plants_cloud
from weedseg_ros.core.stages.overlay import class_colour_table
from weedseg_ros.tools.cli import add_params_argument, console_main
from weedseg_ros.tools.plots import plot_map

__all__ = ["write_ply", "write_pcd", "add_arguments", "run", "main"]


def write_ply(path: str | Path, voxels: np.ndarray) -> Path:
    """Voxels (``VOXEL_DTYPE``) as a binary PLY in class colours."""
    rgb = class_colour_table()[voxels["label"]]
    rows = np.zeros(voxels.size, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                  ("blue", "u1"), ("label", "u1"), ("confidence", "<f4"), ("n_obs", "<u4")])
    for name in ("x", "y", "z", "label", "confidence", "n_obs"):
        rows[name] = voxels[name]
    rows["red"], rows["green"], rows["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    types = {("f", 4): "float", ("u", 1): "uchar", ("u", 4): "uint"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {rows.size}"]
    header += [f"property {types[rows.dtype[n].kind, rows.dtype[n].itemsize]} {n}" for n in rows.dtype.names]
    Path(path).write_bytes(("\n".join(header + ["end_header"]) + "\n").encode() + rows.tobytes())
    return Path(path)


def write_pcd(path: str | Path, voxels: np.ndarray) -> Path:
    """Voxels as a PCL binary PCD (rgb: the class colour packed into a float, as PCL and RViz read it)."""
    rows = np.zeros(voxels.size, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4"), ("label", "u1"),
                                  ("confidence", "<f4"), ("n_obs", "<u4")])
    for name in ("x", "y", "z", "label", "confidence", "n_obs"):
        rows[name] = voxels[name]
    rows["rgb"] = pack_rgb_float(class_colour_table()[voxels["label"]])
    header = ["# .PCD v0.7 - weedseg_ros field map", "VERSION 0.7", "FIELDS x y z rgb label confidence n_obs",
              "SIZE 4 4 4 4 1 4 4", "TYPE F F F F U F U", "COUNT 1 1 1 1 1 1 1", f"WIDTH {rows.size}", "HEIGHT 1",
              "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {rows.size}", "DATA binary"]
    Path(path).write_bytes(("\n".join(header) + "\n").encode() + rows.tobytes())
    return Path(path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 recording directory")
    add_params_argument(parser)
    parser.add_argument("--model", required=True, metavar="model.npz", help="model file from 'weedseg_ros train'")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")


def run(args: argparse.Namespace) -> int:
    from weedseg_ros.core.model_file import load_model
    from weedseg_ros.tools.plants import WHOLE_DRIVE, map_recording

    drive = map_recording(args.bag, load_model(args.model), param_files=args.params, namespace=args.namespace,
                          plant_mapper=WHOLE_DRIVE, max_frames=args.max_frames)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plants, _ = drive.last_states()
    write_ply(out / "map.ply", drive.voxels)
    write_pcd(out / "map.pcd", drive.voxels)
    plot_map(out / "top_view.png", drive.voxels, plants, drive.crop_protection_radius, title=f"field map of {Path(args.bag).name}")
    rows = plants_cloud(plants)
    lines = [",".join(rows.dtype.names)] + [",".join(str(v) for v in row.tolist()) for row in rows]
    (out / "plants.csv").write_text("\n".join(lines) + "\n")
    print(f"{drive.voxels.size} voxels, {plants.size} plants, {int(plants['treatable'].sum())} weed targets -> {out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros export-map``)."""
    return console_main("weedseg_ros export-map", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
