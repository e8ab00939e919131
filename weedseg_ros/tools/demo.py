"""``weedseg_ros demo`` (``make demo``): the whole job on the built-in simulated field, end to end.

1. Simulates the training drives and a test drive on different days with different plants (in parallel), a
   line-scan robot with an IMU by default (its roll/pitch replace the ground line's, as the recording's
   calibration says).
2. Trains the SVM on the training drive's features (the offline runner: the nodes' own stages), with a grid
   search, and compares the feature groups as paper 000 does (iterative selection, per-group accuracy).
3. Starts the on-robot nodes as separate processes, replays the test recording into them over DDS and
   listens on ``/weedseg/classified`` as a manipulator controller would.
4. Scores what arrived against the simulator's ground truth and writes ``OUT/report.md`` with PNGs
   (classified top view, overlay frame, confusion matrix, feature-group chart), printing a short summary.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ContextManager, Sequence

import numpy as np

from weedseg_ros.errors import WeedsegError
from weedseg_ros.graph import absolute, input_subscribers

__all__ = ["add_arguments", "run", "main", "ClassifiedCollector"]

REPO_CONFIG = Path(__file__).resolve().parents[2] / "config" / "weedseg.yaml"
#: Points younger than one sweep of a 10 Hz lidar belong to the newest scan of an integrated cloud (top view: each
#: lidar point once).
NEWEST_SCAN_AGE_S = 0.1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo_out", help="output directory (recordings, model, report)")
    parser.add_argument("--preset", default="boxwood", choices=("boxwood", "sugarbeet"))
    parser.add_argument("--sensor", default="vlp16", choices=("vlp16", "linescan"))
    parser.add_argument("--seconds", type=float, default=12.0, help="length of each simulated drive [s]")
    parser.add_argument("--train-seeds", default="11,33", help="seeds (plants) of the training drives")
    parser.add_argument("--train-days", default="1,3", help="days (light, soil moisture) of the training drives")
    parser.add_argument("--test-seed", type=int, default=22)
    parser.add_argument("--test-day", type=int, default=2)
    parser.add_argument("--rate", type=float, default=None,
                        help="replay rate of the test drive into the nodes (default 1.0, the sensors' rate; 0.5 for the line scanner, "
                             "whose integrated cloud is coloured and classified with every camera frame)")
    parser.add_argument("--imu", action=argparse.BooleanOptionalAction, default=None,
                        help="simulate an IMU, whose roll/pitch the pose corrector then uses (default: for the line "
                             "scanner, whose ground line cannot tell the chassis roll on a rough field)")
    parser.add_argument("--max-points", type=int, default=24000, help="training points (stratified subsample)")
    # C and gamma from a grid search on two validation drives (seeds 33/44, days 3/4), not on the test drive;
    # crop weighted 5x so that calling crop weed is costly (paper 000: the manipulator must spare the crop).
    parser.add_argument("--grid", default="C=1;gamma_factor=0.3",
                        help='SVM grid (gamma = factor / n_features), e.g. "C=1,10,100;gamma_factor=0.3,1,3"')
    parser.add_argument("--class-weight", default="soil=1,crop=5,weed=1,unknown=1", help='"balanced" or per-class weights')
    parser.add_argument("--classes", default="soil,crop,weed,unknown",
                        help="the classes the SVM is trained on (the simulator's unknown: withered foliage)")
    parser.add_argument("--cv", type=int, default=3)
    parser.add_argument("--no-feature-groups", action="store_true", help="skip the feature-group comparison")
    parser.add_argument("--reuse", action="store_true", help="reuse recordings and model already in --out")
    parser.add_argument("--random-state", type=int, default=0)


#: Paper 000's result on boxwood (line scanner + camera, SVM on its selected feature groups).
PAPER_000 = {"accuracy": 0.9541, "crop_to_weed_rate": 0.0039}


def replay_rate(args: argparse.Namespace) -> float:
    """``--rate``, or the sensor's default."""
    return float(args.rate) if args.rate is not None else (0.5 if args.sensor == "linescan" else 1.0)


def simulated_imu(args: argparse.Namespace) -> bool:
    """``--imu``, or the sensor's default (on for the line scanner)."""
    return bool(args.imu) if args.imu is not None else args.sensor == "linescan"


# -- step 1: recordings -------------------------------------------------------------------------------------
def training_runs(args: argparse.Namespace) -> list[tuple[int, int]]:
    """(seed, day) of every training drive."""
    seeds = [int(v) for v in str(args.train_seeds).split(",") if v.strip()]
    days = [int(v) for v in str(args.train_days).split(",") if v.strip()]
    if not seeds or len(seeds) != len(days):
        raise WeedsegError(f"--train-seeds {args.train_seeds} and --train-days {args.train_days} must pair up")
    if (args.test_seed, args.test_day) in zip(seeds, days) or args.test_seed in seeds or args.test_day in days:
        raise WeedsegError("the test drive must have its own seed (plants) and day (light)")
    return list(zip(seeds, days))


def simulate_drives(args: argparse.Namespace, out: Path) -> dict[str, Path]:
    """Simulate the training drives and the test drive in parallel; reuse them with ``--reuse``."""
    runs = {f"train{i + 1}": run for i, run in enumerate(training_runs(args))}
    runs["test"] = (args.test_seed, args.test_day)
    paths = {name: out / name for name in runs}
    processes = {}
    for name, (seed, day) in runs.items():
        if args.reuse and (paths[name] / "metadata.yaml").is_file():
            continue
        if paths[name].exists():
            import shutil

            shutil.rmtree(paths[name])
        cmd = [sys.executable, "-m", "weedseg_ros.tools.simulate", "--preset", args.preset, "--sensor", args.sensor,
               "--seconds", str(args.seconds), "--seed", str(seed), "--day", str(day), "--out", str(paths[name])]
        cmd += ["--imu"] if simulated_imu(args) else []
        log = open(out / f"simulate_{name}.log", "w")  # noqa: SIM115 - closed below
        processes[name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log)
    for name, (process, log) in processes.items():
        code = process.wait()
        log.close()
        if code != 0:
            raise WeedsegError(f"simulating the {name} drive failed (exit {code}); see {out / f'simulate_{name}.log'}")
    return paths


# -- step 3: the manipulator's view -------------------------------------------------------------------------
@dataclass
class ClassifiedCollector:
    """Keeps what a manipulator controller gets on /weedseg/classified (plus the overlay and diagnostics)."""

    clouds: list[tuple[int, float, np.ndarray]] = field(default_factory=list)  # (stamp_ns, received wall, cloud)
    plants: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (stamp_ns, /weedseg/plants rows)
    last_overlay: np.ndarray | None = None
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)
    frame_ids: set[str] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_classified(self, msg: Any) -> None:
        from weedseg_ros.msgs.pointcloud2 import cloud_to_array
        from weedseg_ros.msgs.time import stamp_to_ns

        cloud = np.array(cloud_to_array(msg), copy=True)
        with self.lock:
            self.clouds.append((stamp_to_ns(msg.header.stamp), time.monotonic(), cloud))
            self.frame_ids.add(msg.header.frame_id)

    def on_plants(self, msg: Any) -> None:
        from weedseg_ros.msgs.pointcloud2 import cloud_to_array
        from weedseg_ros.msgs.time import stamp_to_ns

        rows = np.array(cloud_to_array(msg), copy=True)
        with self.lock:
            self.plants.append((stamp_to_ns(msg.header.stamp), rows))

    def on_overlay(self, msg: Any) -> None:
        from weedseg_ros.msgs.image import image_to_rgb

        with self.lock:
            self.last_overlay = image_to_rgb(msg)

    def on_diagnostics(self, msg: Any) -> None:
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}


def _subscribe(node: Any, collector: ClassifiedCollector, overlay: bool = True) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, PointCloud2

    reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(PointCloud2, absolute("classified"), collector.on_classified, reliable)
    node.create_subscription(PointCloud2, absolute("plants"), collector.on_plants, reliable)
    if overlay:  # the classifier draws it only while someone subscribes
        node.create_subscription(Image, absolute("overlay"), collector.on_overlay, QoSProfile(depth=5))
    node.create_subscription(DiagnosticArray, absolute("diagnostics"), collector.on_diagnostics, QoSProfile(depth=50))


def process_usage(pid: int) -> tuple[float, float]:
    """``(cpu_s, rss_mib)`` of a running process from /proc (user + system time; resident set); NaN if gone."""
    import os

    try:
        with open(f"/proc/{pid}/stat") as stat:
            fields = stat.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/statm") as statm:
            pages = int(statm.read().split()[1])
    except (OSError, IndexError, ValueError):
        return float("nan"), float("nan")
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks, pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def run_graph(args: argparse.Namespace, out: Path, test_bag: Path, model_path: Path, *,
              one_process: bool = False, overlay: bool = True,
              during_replay: Callable[[dict[str, int]], ContextManager[Any]] | None = None) -> dict[str, Any]:
    """The node processes (one per graph node, or ``weedseg_all`` with ``one_process``), the test drive replayed into them at
    :func:`replay_rate`; what arrived and when, and each process's CPU seconds over the replay and resident memory.
    ``overlay``: also subscribe the overlay image (for the report), as an operator watching it would.
    ``during_replay``: called with the processes' ids ``{name: pid}``, its context manager is held over the replay
    (e.g. a profiler)."""
    import rclpy

    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.tools.graph import ALL_IN_ONE, GRAPH_NODES, NodeProcesses
    from weedseg_ros.tools.replay import ReplayOptions, Replayer
    from weedseg_ros.tools.ros_process import spinning

    collector = ClassifiedCollector()
    published: dict[int, float] = {}
    from weedseg_ros.dds import use_package_dds_profile

    use_package_dds_profile()
    context = rclpy.Context()
    rclpy.init(args=[], context=context)  # its own arguments are not ROS arguments
    node = rclpy.create_node("weedseg_demo_manipulator", context=context)
    _subscribe(node, collector, overlay)
    background = contextlib.ExitStack()
    background.enter_context(spinning(node))
    files = [REPO_CONFIG, test_bag / "calibration.yaml"]
    env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    if one_process:  # one process holds all the nodes: the node name is part of the parameter name
        names = [ALL_IN_ONE[0]]
        parameters = {ALL_IN_ONE[0]: {f"{n}:model_path": str(model_path) for n in ("feature_extractor", "classifier")}}
    else:
        names = [name for name, _ in GRAPH_NODES]
        parameters = {n: {"model_path": str(model_path)} for n in ("feature_extractor", "classifier")}
    nodes = NodeProcesses(names, files, node_parameters=parameters, env=env, log_dir=out / "logs")
    result: dict[str, Any] = {}
    try:
        nodes.start()
        nodes.wait_ready(node, timeout_s=90.0)
        lidar_topic = absolute("scan" if args.sensor == "linescan" else "lidar_points")

        with BagReader(test_bag) as reader:
            # Clouds carry their scan's header stamp; the replay reports the recording's log time.
            scan_stamp = {m.stamp_ns: stamp_to_ns(reader.decode(m).header.stamp) for m in reader.messages([lidar_topic])}

        def on_publish(message: Any) -> None:
            if message.topic == lidar_topic:
                published[scan_stamp[message.stamp_ns]] = time.monotonic()

        with BagReader(test_bag) as reader:
            inputs = tuple(t for t in (lidar_topic, *(absolute(k) for k in ("imu", "odom", "image", "camera_info")))
                           if t in reader.topics)
            # an input several nodes subscribe (odometry): wait for every one of them to match
            wait_topics = {t: input_subscribers()[t] for t in inputs}
            options = ReplayOptions(rate=replay_rate(args), wait_for_subscribers_s=30.0, topics=inputs,
                                    wait_topics=wait_topics)
            replayer = Replayer(node, reader, options)
            around = (contextlib.nullcontext() if during_replay is None
                      else during_replay({n: p.pid for n, p in nodes.processes.items()}))
            with replayer, around:
                cpu_before = {n: process_usage(p.pid)[0] for n, p in nodes.processes.items()}
                replay = replayer.run(on_publish=on_publish)
        # Let the pipeline drain: stop once nothing new arrived for a few seconds.
        last_count, quiet_since = -1, time.monotonic()
        while time.monotonic() - quiet_since < 4.0 / max(replay_rate(args), 0.1) + 2.0:
            with collector.lock:
                count = len(collector.clouds)
            if count != last_count:
                last_count, quiet_since = count, time.monotonic()
            if nodes.exited():
                break
            time.sleep(0.2)
        time.sleep(1.5)  # one more diagnostics period
        usage = {n: process_usage(p.pid) for n, p in nodes.processes.items()}
        result = {"replay": replay, "published": dict(published), "exited": nodes.exited(),
                  "cpu_s": {n: usage[n][0] - cpu_before[n] for n in usage}, "rss_mib": {n: usage[n][1] for n in usage}}
    finally:
        codes = nodes.stop()
        background.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    result["exit_codes"] = codes
    result["collector"] = collector
    return result


# -- step 4: scoring and the report -------------------------------------------------------------------------
def score_online(collector: ClassifiedCollector, scan_truth: Any = None) -> dict[str, Any]:
    """Ground truth vs label of every visible point of every classified cloud that arrived (``metrics``) and of
    every lidar return once, with the last label a cloud gave it, over the returns observed at least once
    (``per_return``: what a controller that keeps each point's newest label acts on).  The ground truth is
    the clouds' ``gt_label`` field, or for clouds of line scans (a LaserScan carries none) the recording's
    per-beam table ``scan_truth`` (:class:`~weedseg_ros.tools.gt_checks.ScanGroundTruth`)."""
    from weedseg_ros.core.cloud import visible_mask
    from weedseg_ros.tools.metrics import classification_metrics

    truth, predicted, newest_xyz, newest_labels = [], [], [], []
    ids, id_truth, id_labels = [], [], []
    for stamp_ns, _, cloud in collector.clouds:
        names = cloud.dtype.names or ()
        if "gt_label" in names:
            gt = np.asarray(cloud["gt_label"])
        elif scan_truth is not None:
            gt = scan_truth.labels_of_cloud(cloud, stamp_ns)
        else:
            raise WeedsegError("the classified cloud carries no gt_label: the recording has no ground truth")
        rows = visible_mask(cloud)
        truth.append(gt[rows])
        predicted.append(np.asarray(cloud["label"])[rows])
        newest = rows & (np.asarray(cloud["age"]) < NEWEST_SCAN_AGE_S) if "age" in names else rows
        newest_xyz.append(np.column_stack([cloud["x"][newest], cloud["y"][newest], cloud["z"][newest]]))
        newest_labels.append(np.asarray(cloud["label"])[newest])
        if "point_id" in names and "n_obs" in names:
            observed = np.asarray(cloud["n_obs"]) > 0
            ids.append(np.asarray(cloud["point_id"])[observed])
            id_truth.append(gt[observed])
            id_labels.append(np.asarray(cloud["label"])[observed])
    if not truth:
        raise WeedsegError("no classified cloud arrived: see the node logs")
    metrics = classification_metrics(np.concatenate(truth), np.concatenate(predicted))
    per_return = None
    if ids:
        # the last cloud's label of each return: unique over the reversed concatenation keeps the newest
        all_ids = np.concatenate(ids)[::-1]
        _, last = np.unique(all_ids, return_index=True)
        per_return = classification_metrics(np.concatenate(id_truth)[::-1][last], np.concatenate(id_labels)[::-1][last])
    return {"metrics": metrics, "per_return": per_return, "top_xyz": np.vstack(newest_xyz),
            "top_labels": np.concatenate(newest_labels)}


def latencies(collector: ClassifiedCollector, published: dict[int, float]) -> dict[str, float]:
    """End-to-end latency (scan published -> classified cloud received) over the clouds that arrived."""
    values = [received - published[stamp] for stamp, received, _ in collector.clouds if stamp in published]
    if not values:
        return {}
    arr = np.asarray(values)
    return {"mean_s": float(arr.mean()), "median_s": float(np.median(arr)), "p95_s": float(np.percentile(arr, 95)),
            "max_s": float(arr.max())}


def node_timings(collector: ClassifiedCollector) -> dict[str, dict[str, str]]:
    """Per node (last /diagnostics status): mean / max processing time, messages published, drops by reason."""
    table = {}
    for name, values in collector.diagnostics.items():
        node = name.rsplit("/", 1)[-1]
        published = sum(int(float(v)) for k, v in values.items() if k.startswith("published since start"))
        drops = {k.removeprefix("drops ").strip(): v for k, v in values.items() if k.startswith("drops ")}
        table[node] = {
            "mean_ms": values.get("processing time mean since start [ms]", "n/a"),
            "max_ms": values.get("processing time max since start [ms]", "n/a"),
            "published": str(published),
            "drops": ", ".join(f"{k} {v}" for k, v in drops.items()) or "none",
        }
    return table


def compare_feature_groups(train_table: Any, test_table: Any, out: Path, random_state: int,
                           test_points: int = 10000) -> tuple[list[tuple[str, float]], Path]:
    """Paper 000's per-group comparison and iterative selection: trained on the training drive, scored on the
    held-out drive (fixed C / gamma, subsampled, so the 28 fits take seconds, not minutes)."""
    from weedseg_ros.tools import select_features
    from weedseg_ros.tools.training import FeatureTable

    table = FeatureTable.concatenate([train_table, test_table])
    labels = table.gt_label
    rng = np.random.default_rng(random_state)
    known = np.isin(labels, (0, 1, 2))
    train_rows = np.flatnonzero(known[: train_table.n_points])
    test_rows = np.flatnonzero(known[train_table.n_points:]) + train_table.n_points
    if test_rows.size > test_points:
        test_rows = np.sort(rng.choice(test_rows, test_points, replace=False))
    scorer = select_features.make_svm_scorer(max_points=3000, random_state=random_state)
    groups = [g for g in select_features.SELECTION_GROUPS if table.group_names([g])]
    per_group = select_features.per_group_scores(table, labels, scorer, train_rows, test_rows, groups)
    steps = select_features.iterative_selection(table, labels, scorer, train_rows, test_rows, groups, per_group)
    (out / "feature_groups.md").write_text(select_features.selection_markdown(steps, per_group, "accuracy"))
    chart = select_features.plot_selection(steps, per_group, out / "feature_groups.png")
    rows = [(f"{g} alone", v) for g, v in sorted(per_group.items(), key=lambda kv: -kv[1])]
    rows += [(" & ".join(step["selected"]), step["score"]) for step in steps]
    return rows, chart


def roll_pitch_source(params: Any, recorded_topics: Any) -> str:
    """Where the pose corrector's roll/pitch came from on a recording (its ``imu_mode``, the recording's /imu)."""
    node = params.node("pose_corrector")
    mode, sensor = str(node.get("imu_mode", "none")), str(node.get("sensor", "cloud3d"))
    fit = "the ground line in the scan plane" if sensor == "linescan" else "the ground plane fit"
    imu = absolute("imu")
    if mode != "none" and imu in recorded_topics:
        how = "replacing" if mode == "replace" else f"fused (IMU weight {node.get('imu_weight')}) with"
        return f"the IMU ({imu}, imu_mode {mode}: {how} {fit}'s; height z from {fit})"
    limit = (" (without an IMU the chassis roll on a rough field is a known geometric limit: one line a metre ahead "
             "does not see the roll the wheels set)" if sensor == "linescan" else "")
    missing = f" (imu_mode {mode}, but the recording has no {imu})" if mode != "none" else ""
    return f"{fit}{missing}{limit}"


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2%}"


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def paper_000_section(facts: dict[str, Any]) -> list[str]:
    """Paper 000's experiment next to its figures: each feature group alone and the iterative selection
    (trained on the training drives, scored on held-out points), the model's held-out accuracy and crop -> weed
    rate through the nodes, and the support-vector fraction (paper 000's estimate of the expected error)."""
    m = facts["online"]["metrics"]
    lines = ["## Paper 000's experiment", "",
             f"Paper 000 (line scanner + camera over boxwood): accuracy {PAPER_000['accuracy']:.2%}, boxwood -> weed "
             f"{PAPER_000['crop_to_weed_rate']:.2%}.  This run ({facts['sensor']}): held-out accuracy through the nodes "
             f"{_percent(m['accuracy'])}, crop -> weed {_percent(m['crop_to_weed_rate'])}, "
             f"support-vector fraction {_fmt(facts['sv_fraction'])}.", ""]
    if facts.get("feature_groups"):
        best = max((row for row in facts["feature_groups"] if not row[0].endswith(" alone")), key=lambda r: r[1],
                   default=None)
        lines += ["Feature groups (paper 000, Fig. 5/6), fixed C / gamma, held-out points:", "",
                  "| feature set | accuracy |", "|---|---|"]
        lines += [f"| {name} | {_fmt(acc)} |" for name, acc in facts["feature_groups"]]
        if best is not None:
            lines += ["", f"Best selection: {best[0]} ({best[1]:.2%}; paper 000 {PAPER_000['accuracy']:.2%})."]
    else:
        lines.append("(feature-group comparison skipped: --no-feature-groups)")
    return lines + [""]


def plant_scores(collector: ClassifiedCollector, params: Any, test_bag: Path) -> dict[str, Any] | None:
    """The plant-level figures (:func:`weedseg_ros.tools.plants.score_plants`) of what the plant mapper published
    on /weedseg/plants over DDS; None when nothing arrived."""
    from weedseg_ros.core.plant_map import PlantMapConfig
    from weedseg_ros.tools.plants import published_drive, score_plants, simulated_truth

    if not collector.plants:
        return None
    radius = params.config("plant_mapper", PlantMapConfig).crop_protection_radius
    drive = published_drive(collector.plants, [cloud for _, _, cloud in collector.clouds], radius)
    return score_plants(drive, simulated_truth(test_bag))


def plants_section(score: dict[str, Any] | None) -> list[str]:
    """The report's plant-level section (figures and the per-plant table)."""
    from weedseg_ros.tools.plants import missed_summary, passed_summary, plant_table

    if score is None:
        return ["## Plants and weed targets", "", f"(no {absolute('plants')} message arrived)", ""]
    lines = [f"## Plants and weed targets (what {absolute('plants')} published over DDS)", "",
             f"- treatable weed plants found (a target within 3 cm of the true centre): {score['treatable_weeds_found']}/"
             f"{score['treatable_weeds']} ({_percent(score['treatable_found_rate'])}), {passed_summary(score)}; "
             f"median target error {_fmt(score['target_error_median_m'])} m",
             f"- false strikes (targets on no weed): {score['false_strikes']}/{score['targets']} "
             f"({_percent(score['false_strike_rate'])}); crop plants with a target in their protection radius: "
             f"{score['crop_plants_hit']}/{score['crop_plants']} ({_percent(score['crop_hit_rate'])})",
             f"- id switches per plant: {_fmt(score['id_switches_per_plant'])}; all weeds (touching crop included) with a "
             f"weed plant reported: {score['weeds_found_any']}/{score['weeds_seen']}",
             f"- treatable weeds missed, why: {missed_summary(score)}", ""]
    return lines + plant_table(score) + [""]


def write_report(out: Path, facts: dict[str, Any]) -> Path:
    """The demo's Markdown report."""
    from weedseg_ros.tools.evaluate import confusion_markdown
    from weedseg_ros.tools.graph import GRAPH_NODES

    m = facts["online"]["metrics"]
    lines = [
        "# weedseg_ros demo report", "",
        f"Simulated {facts['preset']} field, {facts['sensor']} + camera; training drives (seed, day) {facts['train_runs']}, "
        f"held-out test drive seed {facts['test_seed']} day {facts['test_day']} (other plants, other light).",
        "", f"Roll/pitch of base_link: {facts['roll_pitch_source']}; RMS error against the simulator's true pose "
        f"on the test drive (the pose stage offline): roll {facts['pose_rms']['roll_deg']:.2f} deg, pitch "
        f"{facts['pose_rms']['pitch_deg']:.2f} deg, z {facts['pose_rms']['z_cm']:.2f} cm.",
        "", "## Held-out test drive, through the node processes over DDS", "",
        f"- classified clouds received on {absolute('classified')}: {facts['clouds_received']} "
        f"(scans replayed: {facts['scans_replayed']}, frame {', '.join(sorted(facts['frame_ids']))})",
        f"- points scored (visible, with ground truth soil/crop/weed): {m['n_evaluated']}",
        f"- **accuracy: {_fmt(m['accuracy'])}**, MCC {_fmt(m['mcc'])}",
        f"- **crop -> weed rate: {_fmt(m['crop_to_weed_rate'])}** (crop points called weed), weed -> crop "
        f"{_fmt(m['weed_to_crop_rate'])}",
        f"- offline runner on the same drive (same stages, no DDS): accuracy {_fmt(facts['offline_accuracy'])}",
    ]
    per_return = facts["online"].get("per_return")
    if per_return is not None:
        lines.append(f"- every lidar return once, with the newest label it got ({per_return['n_evaluated']} returns "
                     f"observed at least once): accuracy {_fmt(per_return['accuracy'])}, MCC {_fmt(per_return['mcc'])}, "
                     f"crop -> weed {_fmt(per_return['crop_to_weed_rate'])}, weed -> crop "
                     f"{_fmt(per_return['weed_to_crop_rate'])}")
    lines += [
        "", "| class | precision | recall | support |", "|---|---|---|---|",
    ]
    for name, row in m["per_class"].items():
        lines.append(f"| {name} | {_fmt(row['precision'])} | {_fmt(row['recall'])} | {row['support']} |")
    lines += ["", "Confusion matrix (rows true, columns predicted):", ""] + confusion_markdown(m)
    lat = facts["latency"]
    lines += ["", "## Latency", "",
              f"- end-to-end, scan published -> classified cloud received (replay rate {facts['rate']}): "
              + (f"median {lat['median_s'] * 1000:.0f} ms, p95 {lat['p95_s'] * 1000:.0f} ms, max {lat['max_s'] * 1000:.0f} ms"
                 if lat else "n/a")]
    lines += ["", "| node | processing mean [ms] | max [ms] | published | drops |", "|---|---|---|---|---|"]
    order = [name for name, _ in GRAPH_NODES]
    for name in sorted(facts["node_diagnostics"], key=lambda n: order.index(n) if n in order else 99):
        row = facts["node_diagnostics"][name]
        lines.append(f"| {name} | {row['mean_ms']} | {row['max_ms']} | {row['published']} | {row['drops']} |")
    lines += [""] + plants_section(facts.get("plants"))
    lines += ["## Model", "",
              f"- SVM (RBF, one-vs-one), {facts['n_features']} features; grid {facts['grid']} "
              f"({facts['cv']}-fold CV when it has several points); C, gamma {facts['best_params']}; "
              f"classes {facts['classes']}; class weights {facts['class_weight']}; labels smoothed "
              "over plant objects (smoothing.*)",
              f"- training points {facts['n_train']}, support-vector fraction {_fmt(facts['sv_fraction'])} "
              "(paper 000's estimate of the expected error)", ""]
    lines += paper_000_section(facts)
    lines += ["## Pictures", ""] + [f"![{title}]({Path(p).name})" for title, p in facts["plots"].items()]
    lines += ["", f"Wall time of the whole demo: {facts['wall_s']:.0f} s.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def run(args: argparse.Namespace) -> int:
    import cv2

    from weedseg_ros.core.features import FeatureConfig
    from weedseg_ros.core.model_file import load_model, save_model
    from weedseg_ros.tools.plots import plot_confusion_matrix, plot_top_view
    from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files
    from weedseg_ros.tools.training import parse_class_weight, parse_classes, parse_grid, resolve_labels, train_model

    started = time.monotonic()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"[demo] 1/4 simulating {len(training_runs(args))} training drives and the test drive ({args.seconds:.0f} s each) ...", flush=True)
    bags = simulate_drives(args, out)
    train_bags = [path for name, path in bags.items() if name.startswith("train")]

    print("[demo] 2/4 features of the training drives (the nodes' stages, offline), SVM ...", flush=True)
    params = GraphParameters.from_files(recording_param_files(train_bags[0], REPO_CONFIG))
    feature_config = params.config("feature_extractor", FeatureConfig)
    model_path = out / "model.npz"
    grid = parse_grid(args.grid)
    train_table = load_feature_table(train_bags, feature_config, random_state=args.random_state, frame_stride=2)
    if args.reuse and model_path.is_file():
        model = load_model(model_path)
    else:
        labels = resolve_labels(train_table, "gt")
        model = train_model(train_table, labels, "svm", grid=grid, cv=args.cv, random_state=args.random_state,
                            max_points=args.max_points, feature_config=feature_config,
                            class_weight=parse_class_weight(args.class_weight), classes=parse_classes(args.classes))
        save_model(model_path, model)
    test_table = load_feature_table([bags["test"]], feature_config, colour_reference=model.colour_reference,
                                    random_state=args.random_state, frame_stride=3, max_points_per_frame=1500)
    offline_labels, _ = model.classifier.predict(test_table.X)
    known = test_table.gt_label <= 2
    offline_accuracy = float(np.mean(offline_labels[known] == test_table.gt_label[known]))
    feature_groups = []
    plots: dict[str, Path] = {}
    if not args.no_feature_groups:
        feature_groups, chart = compare_feature_groups(train_table, test_table, out, args.random_state)
        plots["feature-group comparison (paper 000, Fig. 5/6)"] = chart

    print(f"[demo] 3/4 the node processes over DDS, replaying the test drive at rate {replay_rate(args)} ...", flush=True)
    graph = run_graph(args, out, bags["test"], model_path)
    collector: ClassifiedCollector = graph["collector"]
    bad_exits = {n: c for n, c in graph["exit_codes"].items() if c not in (0, -2, 130)}
    if bad_exits:
        print(f"[demo] warning: node exit codes {bad_exits}; logs in {out / 'logs'}", file=sys.stderr)

    print("[demo] 4/4 scoring and report ...", flush=True)
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.tools.gt_checks import ScanGroundTruth, ground_pose_errors
    from weedseg_ros.tools.runner import OfflineGraph

    online = score_online(collector, ScanGroundTruth.from_bag(bags["test"]) if args.sensor == "linescan" else None)
    test_params = GraphParameters.from_files(recording_param_files(bags["test"], REPO_CONFIG))
    with BagReader(bags["test"]) as reader:
        source = roll_pitch_source(test_params, reader.topics)
    plants = plant_scores(collector, test_params, bags["test"])
    pose_errors = ground_pose_errors(bags["test"], OfflineGraph(test_params, extract_features=False))
    pose_rms = dict(zip(("roll_deg", "pitch_deg", "z_cm"), (np.sqrt(np.mean(pose_errors ** 2, axis=0))
                                                             * (180.0 / np.pi, 180.0 / np.pi, 100.0)).tolist()))
    plots["classified top view (newest scan of every cloud)"] = plot_top_view(
        online["top_xyz"], online["top_labels"], out / "classified_top_view.png", "classified field (online)")
    plots["confusion matrix"] = plot_confusion_matrix(online["metrics"], out / "confusion_matrix.png")
    if collector.last_overlay is not None:
        overlay_path = out / "overlay_frame.png"
        cv2.imwrite(str(overlay_path), cv2.cvtColor(collector.last_overlay, cv2.COLOR_RGB2BGR))
        plots["overlay frame (classes drawn into the camera image)"] = overlay_path
    summary = model.metadata.get("training", {})
    facts = {
        "preset": args.preset, "sensor": args.sensor, "train_runs": training_runs(args),
        "test_seed": args.test_seed, "test_day": args.test_day, "rate": replay_rate(args),
        "roll_pitch_source": source, "pose_rms": pose_rms,
        "online": online, "offline_accuracy": offline_accuracy,
        "clouds_received": len(collector.clouds), "scans_replayed": len(graph["published"]),
        "frame_ids": collector.frame_ids, "latency": latencies(collector, graph["published"]),
        "node_diagnostics": node_timings(collector), "n_features": len(model.feature_names),
        "grid": args.grid, "cv": args.cv, "best_params": summary.get("best_params"),
        "class_weight": args.class_weight, "classes": args.classes,
        "n_train": summary.get("n_train"), "sv_fraction": summary.get("support_vector_fraction"),
        "feature_groups": feature_groups, "plots": plots, "wall_s": time.monotonic() - started, "plants": plants,
    }
    report = write_report(out, facts)
    m = online["metrics"]
    (out / "summary.json").write_text(json.dumps({
        "accuracy": m["accuracy"], "mcc": m["mcc"], "crop_to_weed_rate": m["crop_to_weed_rate"],
        "offline_accuracy": offline_accuracy, "clouds_received": len(collector.clouds),
        "support_vector_fraction": facts["sv_fraction"], "roll_pitch_source": source, "pose_rms": pose_rms,
        "per_return": {k: online["per_return"][k] for k in ("accuracy", "mcc", "crop_to_weed_rate", "n_evaluated")}
        if online["per_return"] else None,
        "scans_replayed": len(graph["published"]), "latency": facts["latency"], "wall_s": facts["wall_s"],
        "plants": {k: v for k, v in plants.items() if k != "table"} if plants else None}, indent=2))
    lat = facts["latency"]
    print(f"[demo] accuracy {m['accuracy']:.4f}  MCC {m['mcc']:.4f}  crop->weed {_fmt(m['crop_to_weed_rate'])}  "
          f"(offline {offline_accuracy:.4f}); {len(collector.clouds)} classified clouds of {len(graph['published'])} "
          f"scans; latency p50 {1e3 * lat.get('median_s', float('nan')):.0f} ms p95 "
          f"{1e3 * lat.get('p95_s', float('nan')):.0f} ms; wall {facts['wall_s']:.0f} s")
    if plants:
        from weedseg_ros.tools.plants import targets_summary

        print(f"[demo] plants ({absolute('plants')}): {targets_summary(plants)}, id switches per plant "
              f"{_fmt(plants['id_switches_per_plant'])}")
    print(f"[demo] report: {report}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros demo``)."""
    from weedseg_ros.tools.cli import console_main

    return console_main("weedseg_ros demo", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
