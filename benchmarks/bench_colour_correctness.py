"""Colour correctness of the colouriser on a simulated drive, with and without the occlusion test.

For every coloured point, does its colour come from its own object?  The point's ground-truth class
(``gt_label``) is compared with the simulator's label mask at the pixel it took its colour from.  The same
graph stages as the nodes (offline runner) colour a simulated boxwood drive three times: occlusion test on
(the default), off, and on with the pose corrector's range smoothing switched (``range_smoothing_window`` 4
if it is configured off, else 0).  Goal (issue 4): >= 99 % with the test.  Coverage = coloured / in-image points (the
occlusion test withholds colour from points it takes for hidden).  ``--budget`` adds the oracle run with the
simulator's true pose (``/sim/true_pose``) instead of the estimated ground correction + odometry: the
difference is what pose errors cost, the rest comes from the sensors and the colouriser.

    python benchmarks/bench_colour_correctness.py [--seconds 4] [--preset boxwood] [--seed 5] [--day 3] [--bag DIR] [--budget]
        [--range-noise 0.0]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from weedseg_ros.core.ground import GroundConfig
from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.tools.gt_checks import class_agreement, label_images, run_with_true_pose
from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files, run_recording
from _record import recorded  # noqa: E402

CLASS_NAMES = {SOIL: "soil", CROP: "crop", WEED: "weed", UNKNOWN: "unknown"}
RANGE_SMOOTHING_WINDOW = 4  # the setting measured on the simulated VLP-16 drives (README)


def correctness(bag: Path, occlusion_test: bool, true_pose: bool = False,
                range_smoothing_window: int | None = None) -> tuple[float, int, float, float, dict]:
    """(correct fraction, coloured points, s/frame, coverage, {class: (in image, coloured, correct)})."""
    overrides: dict = {"colouriser": {"occlusion_test": occlusion_test, "drop_invalid": False}}
    if range_smoothing_window is not None:
        overrides["pose_corrector"] = {"range_smoothing_window": range_smoothing_window}
    params = GraphParameters.from_files(recording_param_files(bag), overrides)
    graph = OfflineGraph(params, extract_features=False)
    masks = label_images(bag)
    totals: dict[int, list[int]] = {}
    started = time.perf_counter()
    frames = 0
    results = run_with_true_pose(bag, graph) if true_pose else run_recording(bag, graph=graph)
    for result in results:
        mask = masks.get(result.coloured.image_stamp_ns)
        if mask is None:
            continue
        for label, counts in class_agreement(result.coloured.cloud, mask).items():
            total = totals.setdefault(label, [0, 0, 0])
            for i, n in enumerate(counts):
                total[i] += n
        frames += 1
    in_image = sum(t[0] for t in totals.values())
    coloured = sum(t[1] for t in totals.values())
    correct = sum(t[2] for t in totals.values())
    return (correct / max(coloured, 1), coloured, (time.perf_counter() - started) / max(frames, 1),
            coloured / max(in_image, 1), totals)


def per_class(totals: dict) -> str:
    return ", ".join(f"{CLASS_NAMES.get(c, c)} {100 * t[2] / max(t[1], 1):.1f} % ({100 * t[1] / max(t[0], 1):.0f} % coloured)"
                     for c, t in sorted(totals.items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, help="a simulated recording (default: simulate one)")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--preset", default="boxwood")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--day", type=int, default=3)
    parser.add_argument("--budget", action="store_true", help="also run with the true pose (oracle)")
    parser.add_argument("--range-noise", type=float, help="lidar range noise std of the simulated drive (m; default "
                        "the preset's): 0 separates what the range noise costs from what the pose costs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag
        if bag is None:
            from weedseg_ros.sim.config import sim_config
            from weedseg_ros.sim.recording import simulate_recording

            bag = Path(tmp) / "drive"
            config = sim_config(args.preset, "vlp16", seconds=args.seconds, seed=args.seed, day=args.day)
            if args.range_noise is not None:
                config = dataclasses.replace(config, vlp16=dataclasses.replace(config.vlp16, range_noise=args.range_noise))
            simulate_recording(config, bag, progress=False)
        with_test = correctness(bag, True)
        without = correctness(bag, False)
        configured = GraphParameters.from_files(recording_param_files(bag)).config("pose_corrector", GroundConfig)
        other_window = 0 if configured.range_smoothing_window else RANGE_SMOOTHING_WINDOW
        other = correctness(bag, True, range_smoothing_window=other_window)
        oracle = correctness(bag, True, true_pose=True) if args.budget else None
    name = bag.name if args.bag else f"a {args.seconds:.0f} s {args.preset} drive (seed {args.seed}, day {args.day})"
    if args.range_noise is not None and not args.bag:
        name += f", range noise {100 * args.range_noise:g} cm"
    print(f"colour correctness on {name}:")
    print(f"  occlusion test on : {100 * with_test[0]:6.2f} % of {with_test[1]} coloured points, "
          f"{100 * with_test[3]:.1f} % of the in-image points coloured "
          f"({1000 * with_test[2]:.0f} ms/frame incl. pose + integration)")
    print(f"    per class: {per_class(with_test[4])}")
    print(f"  occlusion test off: {100 * without[0]:6.2f} % of {without[1]} coloured points")
    print(f"  wrong-object colours removed by the test: {100 * (1 - (1 - with_test[0]) / max(1 - without[0], 1e-12)):.1f} %")
    print(f"  range smoothing window {other_window} instead of {configured.range_smoothing_window} (occlusion test on): "
          f"{100 * other[0]:6.2f} % of {other[1]} coloured points, {100 * other[3]:.1f} % of the in-image points "
          f"coloured ({other[1] / max(with_test[1], 1):.2f}x the points coloured)")
    print(f"    per class: {per_class(other[4])}")
    if oracle is not None:
        print(f"  true pose (oracle): {100 * oracle[0]:6.2f} % of {oracle[1]} coloured points, "
              f"{100 * oracle[3]:.1f} % coloured -> pose errors cost {100 * (oracle[0] - with_test[0]):.2f} points")
        print(f"    per class: {per_class(oracle[4])}")


if __name__ == "__main__":
    with recorded(__file__):
        main()
