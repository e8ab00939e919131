"""Colour correctness of the colouriser on a simulated drive, with and without the occlusion test.

For every coloured point, does its colour come from its own object?  The point's ground-truth class
(``gt_label``) is compared with the simulator's label mask at the pixel it took its colour from.  The same
graph stages as the nodes (offline runner) colour a simulated boxwood drive twice: occlusion test on (the
default) and off.  Goal (issue 4): >= 99 % with the test.

    python benchmarks/bench_colour_correctness.py [--seconds 4] [--preset boxwood] [--bag DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from weedseg_ros.tools.gt_checks import colour_agreement, label_images
from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files, run_recording


def correctness(bag: Path, occlusion_test: bool) -> tuple[float, int, float]:
    params = GraphParameters.from_files(recording_param_files(bag),
                                        {"colouriser": {"occlusion_test": occlusion_test, "drop_invalid": False}})
    graph = OfflineGraph(params, extract_features=False)
    masks = label_images(bag)
    checked = correct = 0
    started = time.perf_counter()
    frames = 0
    for result in run_recording(bag, graph=graph):
        mask = masks.get(result.coloured.image_stamp_ns)
        if mask is None:
            continue
        n, ok = colour_agreement(result.coloured.cloud, mask)
        checked += n
        correct += ok
        frames += 1
    return correct / max(checked, 1), checked, (time.perf_counter() - started) / max(frames, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, help="a simulated recording (default: simulate one)")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--preset", default="boxwood")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag
        if bag is None:
            from weedseg_ros.sim.config import sim_config
            from weedseg_ros.sim.recording import simulate_recording

            bag = Path(tmp) / "drive"
            simulate_recording(sim_config(args.preset, "vlp16", seconds=args.seconds, seed=5, day=3), bag, progress=False)
        with_test = correctness(bag, True)
        without = correctness(bag, False)
    print(f"colour correctness on {bag.name if args.bag else f'a {args.seconds:.0f} s {args.preset} drive'}:")
    print(f"  occlusion test on : {100 * with_test[0]:6.2f} % of {with_test[1]} coloured points "
          f"({1000 * with_test[2]:.0f} ms/frame incl. pose + integration)")
    print(f"  occlusion test off: {100 * without[0]:6.2f} % of {without[1]} coloured points")
    print(f"  wrong-object colours removed by the test: {100 * (1 - (1 - with_test[0]) / max(1 - without[0], 1e-12)):.1f} %")


if __name__ == "__main__":
    main()
