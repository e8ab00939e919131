"""The umbrella command line: ``weedseg_ros <subcommand> ...``.

Subcommand modules are imported only when used, so ``weedseg_ros --help`` stays instant and a robot without
the offline dependencies (scikit-learn, matplotlib, open3d) can still run ``replay``.  Every subcommand module
exposes ``add_arguments(parser)`` and ``run(args) -> int``; most are also console scripts of their own.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Any, Callable, Sequence

from weedseg_ros import __version__
from weedseg_ros.errors import ConfigError, WeedsegError
from weedseg_ros.graph import absolute

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("weedseg_ros.tools.simulate", "simulate a field drive and write a rosbag2 recording"),
    "replay": ("weedseg_ros.tools.replay", "publish a rosbag2 recording with its original timing and QoS"),
    "record": ("weedseg_ros.tools.record", "record topics into a rosbag2 recording"),
    "run-offline": ("weedseg_ros.tools.runner", "run the node graph's core objects over a recording, no DDS"),
    "train": ("weedseg_ros.tools.train", "train an SVM / GMM / K-means model from recordings"),
    "evaluate": ("weedseg_ros.tools.evaluate", "evaluate a model on a recording and write a report"),
    "train-images": ("weedseg_ros.tools.train_images", "train a model on an annotated image folder"),
    "evaluate-images": ("weedseg_ros.tools.evaluate_images", "evaluate a model on an annotated image folder"),
    "export-returns": ("weedseg_ros.tools.export_returns",
                       "a simulated recording's frames as an image folder with the lidar returns the graph saw"),
    "export-map": ("weedseg_ros.tools.export_map", "the fused field map of a recording as PLY, PCD and a top view"),
    "camera-offset": ("weedseg_ros.tools.camera_offset",
                      "the camera's time offset (camera_time_offset) and turn (camera_to_base) from a recording"),
    "select-features": ("weedseg_ros.tools.select_features", "iterative feature-group selection (paper 000)"),
    "demo": ("weedseg_ros.tools.demo", "simulate, train, run the five nodes over DDS and report"),
}


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<16} {text}" for name, (_, text) in SUBCOMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="weedseg_ros",
        description="Crop / weed / soil segmentation from lidar + camera for ROS 2 (Jazzy).",
        epilog=f"subcommands:\n{lines}\n\n'weedseg_ros <subcommand> --help' shows a subcommand's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"weedseg_ros {__version__}")
    parser.add_argument("subcommand", nargs="?", choices=sorted(SUBCOMMANDS), metavar="subcommand")
    return parser


def console_main(
    prog: str,
    description: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], Any],
    argv: Sequence[str] | None = None,
) -> int:
    """Body of a subcommand's ``main()``: parse ``argv`` with ``add_arguments`` and ``run`` it.

    A :class:`WeedsegError` prints one ``<prog>: error: ...`` line and returns 2.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(run(args) or 0)
    except WeedsegError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2


CALIBRATION_FILE = "calibration.yaml"  # a simulated recording's extrinsics, next to its metadata.yaml


def in_namespace(topic: str, namespace: str = "/") -> str:
    """An absolute ``topic`` of the root namespace (``/lidar/points``: a node's relative name resolved there)
    as it resolves in ``namespace``: ``/robot1/lidar/points`` in ``/robot1``."""
    prefix = namespace.strip("/")
    return f"/{prefix}{topic}" if prefix else topic


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``["/a:=/b", ...]`` -> ``{"/a": "/b"}``; ConfigError on anything else."""
    remaps: dict[str, str] = {}
    for item in items:
        source, sep, target = item.partition(":=")
        if not sep or not source.startswith("/") or not target.startswith("/"):
            raise ConfigError(f"remap {item!r} must look like /from:=/to (absolute topic names)")
        remaps[source] = target
    return remaps


def add_params_argument(parser: argparse.ArgumentParser) -> None:
    """``--params FILE ...``, ``--namespace NS`` and ``--remap FROM:=TO ...``: the node graph's parameter files
    (merged as rcl merges them) and namespace, as the nodes had them, and the recorded topics to read as the
    graph's inputs (a driver's ``/velodyne_points`` as ``/lidar/points``), as ``replay --remap`` publishes them."""
    parser.add_argument("--params", nargs="+", action="extend", default=None, metavar="FILE",
                        help=f"parameter files, in the order the nodes get them (default: config/weedseg.yaml + the recording's "
                             f"{CALIBRATION_FILE}); give your robot's file for recordings of your robot; repeated, the "
                             "files add up")
    parser.add_argument("--namespace", default="/", metavar="NS",
                        help="the namespace the nodes ran in when the recording was made (__ns): its topics "
                             f"({absolute('lidar_points', '/NS')}, ...) are read and the parameter sections that apply there")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO",
                        help="read the recorded topic FROM as the graph's input TO, e.g. "
                             f"/velodyne_points:={absolute('lidar_points')} (TO is used as given, --namespace does not "
                             "prefix it)")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``weedseg_ros`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not argv or argv[0].startswith("-"):
        top.parse_args(argv)  # handles --help / --version and exits
        top.print_help()
        return 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        top.error(f"unknown subcommand {name!r} (choose from {', '.join(SUBCOMMANDS)})")
    return _run_subcommand(name, f"weedseg_ros {name}", rest)


def _run_subcommand(name: str, prog: str, argv: Sequence[str]) -> int:
    """Import subcommand ``name``'s module and run it; an import that fails on a missing optional package
    (:class:`WeedsegError`) is one line on stderr and exit code 2, not a traceback."""
    module_name, text = SUBCOMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except WeedsegError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    try:
        return console_main(prog, text, module.add_arguments, module.run, argv)
    except KeyboardInterrupt:
        return 130


def _console_script(name: str) -> Callable[[Sequence[str] | None], int]:
    def script(argv: Sequence[str] | None = None) -> int:
        return _run_subcommand(name, name, list(sys.argv[1:] if argv is None else argv))

    script.__name__ = script.__qualname__ = f"{name}_main"
    script.__doc__ = f"Console script ``{name}`` (= ``weedseg_ros {name}``), imported only when run."
    return script


#: The stand-alone console scripts of the bag tools (``ros2 run weedseg_ros replay``): entry points here, not
#: in their modules, so that a missing rosbags is reported as by ``weedseg_ros <tool>``.
replay_main = _console_script("replay")
record_main = _console_script("record")


if __name__ == "__main__":
    sys.exit(main())

