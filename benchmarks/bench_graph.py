"""The node graph at the sensor rate: a simulated drive replayed into the nodes, measured as a manipulator sees it.

Simulates a 20 s VLP-16 10 Hz + camera 10 Hz + odometry drive (and a short training drive for the model) once,
then replays the drive into the five node processes and, separately, into ``weedseg_all``, at rate 1.0 and
2.0, with a subscriber to ``/weedseg/classified``.  Per run it prints: scans classified / scans replayed,
latency (scan stamp published -> classified cloud received) median / p95 / max, CPU ms per replayed frame
and resident memory per process.  Goals on a 2-core machine: at 1.0x >= 99 % classified with p95 <= 150 ms;
at 2.0x >= 95 % classified.

It also times, on the drive's own frames (offline runner, same stages as the nodes), the per-frame work of
the feature extractor and the classifier as they are now (the points each image observes, the buffer as
neighbourhood) against the previous way (every point of every integrated cloud featured and classified),
in microseconds per point, and the SVM per point.

    .venv/bin/python benchmarks/bench_graph.py [--seconds 20] [--rates 1.0,2.0] [--keep DIR] [--profile]

``--profile`` also samples each node process with py-spy during the replay and prints where its CPU goes
(the stage, message conversion, publish, take, rclpy's executor, the shell: ``benchmarks/_profile.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from weedseg_ros.tools import demo  # noqa: E402
import _profile  # noqa: E402
from _record import recorded  # noqa: E402


def simulate(out: Path, seconds: float) -> dict[str, Path]:
    args = argparse.Namespace(preset="boxwood", sensor="vlp16", seconds=seconds, train_seeds="11", train_days="1",
                              test_seed=22, test_day=2, reuse=True, imu=None)
    return demo.simulate_drives(args, out)


def train(bag: Path, out: Path) -> Path:
    from weedseg_ros.core.features import FeatureConfig
    from weedseg_ros.core.model_file import save_model
    from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files
    from weedseg_ros.tools.training import train_model

    path = out / "model.npz"
    if path.is_file():
        return path
    config = GraphParameters.from_files(recording_param_files(bag, demo.REPO_CONFIG)).config("feature_extractor",
                                                                                              FeatureConfig)
    table = load_feature_table([bag], config, max_points_per_frame=1500, frame_stride=1)
    model = train_model(table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0,
                        max_points=12000, feature_config=config, class_weight={0: 1.0, 1: 5.0, 2: 1.0})
    return save_model(path, model)


def graph_figures(result: dict) -> dict:
    collector = result["collector"]
    published = result["published"]
    latency = demo.latencies(collector, published)
    stamps = {stamp for stamp, _, _ in collector.clouds}
    scans = len(published)
    return {
        "classified": len(stamps & set(published)), "replayed": scans,
        "latency_ms": {k.removesuffix("_s"): 1e3 * v for k, v in latency.items()},
        "cpu_ms_per_frame": {n: 1e3 * v / max(scans, 1) for n, v in result["cpu_s"].items()},
        "rss_mib": result["rss_mib"],
        "drops": {n: d["drops"] for n, d in demo.node_timings(collector).items()},
    }


def run_graphs(test_bag: Path, model: Path, out: Path, rates: list[float],
               profile: bool = False) -> list[tuple[str, float, dict]]:
    rows = []
    for one_process in (False, True):
        for rate in rates:
            args = argparse.Namespace(rate=rate, sensor="vlp16")
            name = "weedseg_all" if one_process else "five processes"
            log_dir = out / f"{'all' if one_process else 'five'}_{rate}"
            log_dir.mkdir(parents=True, exist_ok=True)
            profiled = (lambda pids, to=log_dir / "profile": _profile.sampled(pids, to)) if profile else None
            result = demo.run_graph(args, log_dir, test_bag, model, one_process=one_process, overlay=False,
                                    during_replay=profiled)
            figures = graph_figures(result)
            if profile:
                figures["cpu_split"] = {n: _profile.split(log_dir / "profile" / f"{n}.txt") for n in result["cpu_s"]}
            rows.append((name, rate, figures))
            lat = figures["latency_ms"]
            share = figures["classified"] / max(figures["replayed"], 1)
            print(f"{name:15s} rate {rate:.1f}: {figures['classified']}/{figures['replayed']} scans classified "
                  f"({100 * share:.1f} %), latency median {lat.get('median', float('nan')):.0f} / p95 "
                  f"{lat.get('p95', float('nan')):.0f} / max {lat.get('max', float('nan')):.0f} ms", flush=True)
            for process in figures["cpu_ms_per_frame"]:
                shares = figures.get("cpu_split", {}).get(process)
                where = ("; " + ", ".join(f"{k} {v:.0%}" for k, v in shares.items())) if shares else ""
                print(f"    process {process:18s} CPU {figures['cpu_ms_per_frame'][process]:6.1f} ms/frame, RSS "
                      f"{figures['rss_mib'][process]:6.0f} MiB{where}")
            for node, drops in figures["drops"].items():
                print(f"    node {node:21s} drops {drops}")
    return rows


def per_point_costs(test_bag: Path, model_path: Path, max_frames: int = 40) -> dict:
    """Per-frame feature + classification work now (observed points) and before (whole buffer), same frames."""
    from weedseg_ros.core.model_file import load_model
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files, run_recording

    model = load_model(model_path)
    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(test_bag, demo.REPO_CONFIG)), model=model,
                         extract_features=True)
    from weedseg_ros.core.stages.classification import ClassificationStage

    timing = ClassificationStage(model, graph.classification.config, graph.classification.smoothing)  # own state
    now_s = before_s = svm_s = 0.0
    observed = buffered = 0
    for index, result in enumerate(run_recording(test_bag, graph=graph, max_frames=max_frames)):
        frame = result.coloured
        if index < 10:  # the buffer fills up
            continue
        stage = graph.features
        start = time.perf_counter()
        whole = stage.extractor.extract(frame.cloud, frame.rgb_image)  # every point of the integrated cloud
        graph.classification._predict(whole)
        before_s += time.perf_counter() - start
        buffered += frame.cloud.size
        # now: the rows this frame observed (as the feature stage chose them), featured with the buffer as
        # neighbourhood, classified and fused into the whole buffer's labels
        rows = np.flatnonzero(np.isin(frame.cloud["point_id"], result.features["point_id"]))
        start = time.perf_counter()
        features = stage.extractor.extract(frame.cloud.reshape(-1), frame.rgb_image, rows=rows)
        timing.classify(features, frame.cloud, frame.stamp_ns)
        now_s += time.perf_counter() - start
        observed += rows.size
        start = time.perf_counter()
        graph.classification._predict(whole)
        svm_s += time.perf_counter() - start
    frames = max(index - 9, 1)
    return {"frames": frames, "points_per_frame": buffered / frames, "observed_per_frame": observed / frames,
            "before_ms_per_frame": 1e3 * before_s / frames, "now_ms_per_frame": 1e3 * now_s / frames,
            "before_us_per_buffer_point": 1e6 * before_s / max(buffered, 1),
            "now_us_per_new_point": 1e6 * now_s / max(observed, 1), "svm_us_per_point": 1e6 * svm_s / max(buffered, 1)}


def print_cpu_bounds(rows: list[tuple[str, float, dict]], scan_rate_hz: float) -> None:
    """The share of scans the machine's cores can classify at each rate, from the CPU per scan of the 1.0x run
    (every scan processed): ``cores / (CPU per scan x scan rate x rate)``, capped at 100 %.  The replay and the
    subscriber's own CPU are not counted, so the true bound is lower."""
    cores = os.cpu_count() or 1
    for name, rate, figures in rows:
        if name != "five processes" or rate != 1.0 or figures["classified"] < figures["replayed"] * 0.95:
            continue  # weedseg_all runs its Python on one core at a time (the GIL)
        per_scan_ms = sum(figures["cpu_ms_per_frame"].values())
        bounds = ", ".join(f"{r:.1f}x at most {min(1.0, cores * 1e3 / (per_scan_ms * scan_rate_hz * r)):.0%}"
                           for r in sorted({row[1] for row in rows}))
        print(f"CPU bound, {name}: {per_scan_ms:.0f} ms of CPU per scan at 1.0x on {cores} cores: {bounds} of the "
              f"scans classified")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rates", default="1.0,2.0")
    parser.add_argument("--keep", help="work folder to keep (drives and model are reused from it)")
    parser.add_argument("--profile", action="store_true",
                        help="sample each process with py-spy during the replay and print where its CPU goes "
                             "(stage, conversion, publish, take, executor, shell; benchmarks/_profile.py)")
    args = parser.parse_args()
    if args.profile and not _profile.available():
        parser.error("--profile needs py-spy on PATH (pip install py-spy)")
    rates = [float(r) for r in args.rates.split(",")]
    tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="bench_graph_")
    out = Path(args.keep or tmp.name)
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    bags = simulate(out, args.seconds)
    model = train(bags["train1"], out)
    print(f"drives and model ready in {time.monotonic() - started:.0f} s", flush=True)
    costs = per_point_costs(bags["test"], model)
    print(f"per frame ({costs['points_per_frame']:.0f} buffered, {costs['observed_per_frame']:.0f} observed points): "
          f"features + classification {costs['now_ms_per_frame']:.1f} ms now, {costs['before_ms_per_frame']:.1f} ms "
          f"featuring and classifying the whole buffer ({costs['before_ms_per_frame'] / costs['now_ms_per_frame']:.1f}x); "
          f"{costs['now_us_per_new_point']:.1f} us per new point; SVM {costs['svm_us_per_point']:.1f} us per point",
          flush=True)
    rows = run_graphs(bags["test"], model, out, rates, profile=args.profile)
    print_cpu_bounds(rows, scan_rate_hz=10.0)
    (out / "bench_graph.json").write_text(json.dumps({"costs": costs, "runs": rows}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    with recorded(__file__):
        sys.exit(main())
