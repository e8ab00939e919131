"""The drive of the long-day checks (a simulated recording and a model trained on it) and the graph's processes
that run it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from weedseg_ros.graph import absolute
from weedseg_ros.tools.graph import ALL_IN_ONE, GRAPH_NODES, NodeProcesses

REPO = Path(__file__).resolve().parents[3]
SCAN_TOPICS = {"vlp16": absolute("lidar_points"), "linescan": absolute("scan")}
#: Environment of the node processes: one BLAS thread each (the machine has few cores); a crash (SIGSEGV,
#: SIGABRT...) prints every thread's Python stack into the node's log.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}


@dataclass(frozen=True)
class Drive:
    """A simulated drive (rosbag2 with calibration.yaml) and a model trained on it with the nodes' features."""

    bag: Path
    model: Path
    scan_stamps: tuple[int, ...]  # header stamps of the drive's scans, in order
    params: tuple[Path, ...]
    scan_topic: str = SCAN_TOPICS["vlp16"]

    @property
    def span_s(self) -> float:
        return (self.scan_stamps[-1] - self.scan_stamps[0]) / 1e9


def prepare_drive(out: Path, seconds: float = 3.0, seed: int = 7, *, sensor: str = "vlp16", imu: bool = False,
                  compression: str = "none") -> Drive:
    """The drive (``sensor`` of :data:`SCAN_TOPICS`, optionally with an IMU and compressed images) and its model
    in ``out`` (made once, reused while present)."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns

    out.mkdir(parents=True, exist_ok=True)
    variant = "".join(f"_{v}" for v, on in ((sensor, sensor != "vlp16"), ("imu", imu), (compression, compression != "none"))
                      if on)
    bag = out / f"drive_{seconds:g}s_{seed}{variant}"
    model = out / f"model_{seconds:g}s_{seed}{variant}.npz"
    if not (bag / "metadata.yaml").exists():
        from weedseg_ros.sim.config import sim_config
        from weedseg_ros.sim.recording import simulate_recording

        if bag.exists():
            import shutil

            shutil.rmtree(bag)
        import dataclasses

        config = sim_config("boxwood", sensor, seconds=seconds, seed=seed, day=2)
        config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=imu),
                                     camera=dataclasses.replace(config.camera, compression=compression))
        simulate_recording(config, bag, progress=False)
    if not model.exists():
        from weedseg_ros.core.features import FeatureConfig
        from weedseg_ros.core.model_file import save_model
        from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files
        from weedseg_ros.tools.training import train_model

        config = GraphParameters.from_files(recording_param_files(bag)).config("feature_extractor", FeatureConfig)
        table = load_feature_table([bag], config, max_points_per_frame=600)
        trained = train_model(table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0,
                              max_points=3000)
        save_model(model, trained)
    with BagReader(bag) as reader:
        stamps = tuple(stamp_to_ns(reader.decode(m).header.stamp) for m in reader.messages([SCAN_TOPICS[sensor]]))
    return Drive(bag, model, stamps, (REPO / "config" / "weedseg.yaml", bag / "calibration.yaml"), SCAN_TOPICS[sensor])


#: Node parameters that make every node take every message: for checks that compare two passes of a drive, so
#: that what a busy machine skips or its transport drops does not count as lost.  No skipping while busy,
#: reliable sensor inputs (the passes are replayed reliable: :func:`~weedseg_ros.tools.longday.probe.replay_pass`)
#: and queues deep enough for a whole pass.
EVERY_MESSAGE = {"qos.newest_only": False, "qos.input_reliability": "reliable", "qos.input_depth": 200,
                 "qos.state_depth": 2000, "qos.depth": 200}


def node_processes(drive: Drive, one_process: bool, log_dir: Path | None = None,
                   parameters: dict[str, Any] | None = None) -> NodeProcesses:
    """The graph with the drive's model (and ``parameters`` for every node): the five node processes, or
    ``weedseg_all``."""
    if one_process:
        names = [ALL_IN_ONE[0]]
        per_node = {ALL_IN_ONE[0]: {f"{n}:model_path": str(drive.model) for n in ("feature_extractor", "classifier")}}
    else:
        names = [name for name, _ in GRAPH_NODES]
        per_node = {n: {"model_path": str(drive.model)} for n in ("feature_extractor", "classifier")}
    every_node = dict(parameters or {})
    return NodeProcesses(names, drive.params, parameters=every_node, node_parameters=per_node, env=NODE_ENV,
                         log_dir=log_dir)



def node_names(nodes: NodeProcesses) -> list[str]:
    """The graph's nodes ``nodes`` runs (``weedseg_all`` runs them all)."""
    return [n for n, _ in GRAPH_NODES] if ALL_IN_ONE[0] in nodes.nodes else list(nodes.nodes)
