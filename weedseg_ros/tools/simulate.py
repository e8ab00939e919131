"""``weedseg_ros simulate``: drive a simulated robot along a simulated field and record a rosbag2.

Example::

    weedseg_ros simulate --preset boxwood --sensor vlp16 --seconds 20 --seed 1 --day 1 --out /tmp/train

writes the recording to ``/tmp/train`` (metadata.yaml + storage file) together with ``calibration.yaml``
(a ROS 2 parameter file with the sensor mounts, for every node) and ``sim_config.json`` (the full config).
Training and test recordings should differ in both ``--seed`` (plants) and ``--day`` (illumination).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Sequence

from weedseg_ros.errors import ConfigError
from weedseg_ros.graph import absolute
from weedseg_ros.sim.config import PRESETS, sim_config

__all__ = ["add_arguments", "run", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``simulate`` subcommand."""
    parser.add_argument("--preset", choices=PRESETS, default="boxwood", help="field kind (default boxwood)")
    parser.add_argument("--sensor", choices=("vlp16", "linescan"), default="vlp16", help="lidar (default vlp16)")
    parser.add_argument("--seconds", type=float, default=20.0, help="duration of the drive [s] (default 20)")
    parser.add_argument("--seed", type=int, default=1, help="field seed: which plants and weeds (default 1)")
    parser.add_argument("--day", type=int, default=1, help="day: which illumination (default 1)")
    parser.add_argument("--out", default=None, help="output recording directory (must not exist)")
    parser.add_argument("--export-images", default=None, metavar="DIR",
                        help="write the camera frames (as the graph decodes them from the recording) and their label "
                             "masks as an annotated image folder (images/, annotations/, masks/, "
                             "train_test_split.yaml: first half train) instead of or besides the recording")
    parser.add_argument("--export-every", type=int, default=1, metavar="N", help="export every N-th camera frame")
    parser.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3", help="rosbag2 storage")
    colour = parser.add_mutually_exclusive_group()
    colour.add_argument("--bayer", dest="bayer", action="store_true", default=True, help="raw bayer_rggb8 images (default)")
    colour.add_argument("--rgb", dest="bayer", action="store_false", help="rgb8 images")
    colour.add_argument("--compressed", choices=("jpeg", "png"), default=None,
                        help="colour images as image_transport's compressed (CompressedImage on "
                             f"{absolute('image', transport='compressed')})")
    layout = parser.add_mutually_exclusive_group()
    layout.add_argument("--organized", dest="organized", action="store_true", default=True,
                        help="organized VLP-16 cloud, firings x 16 rings with NaN (default, as the driver)")
    layout.add_argument("--flat", dest="organized", action="store_false", help="flat cloud of valid points")
    parser.add_argument("--imu", action="store_true", help=f"also simulate {absolute('imu')} (100 Hz)")
    parser.add_argument("--speed", type=float, default=None, help="robot speed [m/s] (default 0.4)")
    parser.add_argument("--width", type=int, default=None, help="camera image width [px] (default 640)")
    parser.add_argument("--height", type=int, default=None, help="camera image height [px] (default 480)")
    parser.add_argument("--camera-rate", type=float, default=None, help="camera frame rate [Hz] (default 10)")
    parser.add_argument("--camera-latency", type=float, default=None, metavar="S",
                        help="stamp camera frames S seconds after their exposure, as a driver that stamps frames on "
                             "arrival does (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="camera render processes (default: 2 on 2+ cores)")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Build the configuration from ``args`` and write the recording; returns the exit code."""
    from weedseg_ros.sim.recording import simulate_recording  # noqa: PLC0415 - keeps --help instant

    robot_changes = {"imu": bool(args.imu)}
    config = sim_config(args.preset, args.sensor, seconds=args.seconds, seed=args.seed, day=args.day,
                        speed=args.speed)
    camera_changes = {"bayer": bool(args.bayer) and not args.compressed, "compression": args.compressed or "none"}
    for name, value in (("width", args.width), ("height", args.height), ("rate", args.camera_rate),
                        ("stamp_latency", args.camera_latency)):
        if value is not None:
            camera_changes[name] = value
    config = dataclasses.replace(
        config,
        robot=dataclasses.replace(config.robot, **robot_changes),
        camera=dataclasses.replace(config.camera, **camera_changes),
        vlp16=dataclasses.replace(config.vlp16, organized=bool(args.organized)),
    )
    if args.out is None and args.export_images is None:
        raise ConfigError("give --out (a recording) and/or --export-images (an image folder)")
    if args.export_images is not None:
        from weedseg_ros.sim.image_export import export_image_dataset  # noqa: PLC0415

        ids = export_image_dataset(config, args.export_images, every=args.export_every)
        print(f"wrote {len(ids)} annotated frames to {args.export_images}")
    if args.out is None:
        return 0
    summary = simulate_recording(config, args.out, storage=args.storage, progress=args.progress, workers=args.workers)
    counts = ", ".join(f"{topic} {count}" for topic, count in sorted(summary.message_counts.items()))
    print(f"wrote {summary.bag_dir} ({summary.storage}, {summary.seconds:g} s simulated in "
          f"{summary.wall_seconds:.1f} s): {counts}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``weedseg_simulate``."""
    from weedseg_ros.errors import WeedsegError  # noqa: PLC0415

    parser = argparse.ArgumentParser(prog="weedseg_simulate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except WeedsegError as err:
        print(f"weedseg_simulate: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
