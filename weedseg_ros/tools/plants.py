"""Plants of a recording (the offline runner's plant mapper) and their plant-level score against the simulator.

:func:`map_recording` runs the graph over a recording with a model and keeps, per frame, the plants the
plant mapper reports (the node's core, so what the node would publish).  :func:`simulated_truth` reads a
simulated recording's plant table (``sim_config.json`` -> the field model) and the odometry drift
(``/odom`` vs ``/sim/true_pose``: the true plant centres are in the field frame, the map in odom, and
:func:`score_plants` moves them into odom with the drift at each report's ``last_seen``, the stamp of the
plant's newest evidence: odometry placed the plant in odom then, and the drift it gathers after the plant
left the sensors is the controller's dead reckoning, not a mapping error).

Plant-level figures (``score_plants``), over the plants the camera saw (at least ``min_points`` observed classified
returns with the plant's ``gt_instance``):

* treatable weed plants: true weeds whose centre is ``crop_protection_radius`` + their radius clear of every
  true crop plant's disc; *found* when a target (a reported plant's last state with ``treatable``) lies within
  ``match_distance`` of the true centre; the position error of found targets;
* false strikes: targets within ``match_distance`` (or the weed's radius) of no true weed's centre;
* crop plants hit: true crop plants with a target inside their radius + ``crop_protection_radius``;
* id switches: the distinct ids matched to one true plant over the drive, minus one, per plant (a report is
  matched to the nearest true plant whose centre is within max(``match_distance``, its radius));
* all weeds (touching crop included): true weeds with a reported weed plant within ``match_distance``;
* of the treatable weeds, those the camera *passed over* (the robot drove on until the weed's centre was at or
  behind the camera's mount along the driving direction, ``SimulatedTruth.camera_x``; true poses): a weed still
  ahead of the camera when the recording ends was seen only from afar and obliquely, and a robot that drives on
  sees it again before its tool reaches it; ``treatable_passed_found`` of ``treatable_weeds_passed``.

Every treatable weed that was not found gets a reason (``MISS_REASONS``) from the reported plant (last states)
nearest its centre among those whose disc comes within max(``match_distance``, its radius) of it: ``not
reported`` (there is none), ``called crop`` (a crop plant: the weed called crop or swallowed by one), ``off
centre`` (a weed plant farther than ``match_distance``: merged with a neighbour or its stem estimated off),
``near crop`` (a weed plant within ``match_distance``, too close to a crop plant's estimated extent to be a
target), ``unsure`` (within ``match_distance``, clear of crop, below ``min_target_confidence``);
``missed_<reason>`` counts them.

The *oracle* plant map (``sources`` with ``"truth"``) is fed the same classified clouds with the simulator's
``gt_label`` in place of the classifier's label (confidence 1; the same observed returns, ``n_obs`` and
``point_id``): its figures are what the map's geometry (voxels, clustering, centre, radius, confirmation,
protection rule) allows with a perfect classifier, the bound the classifier's figures are judged against.
The *instance oracle* (``"instances"``, :class:`InstanceMaps`) goes one step further: one plant map per true
plant, fed only that plant's returns (true label, confidence 1), the union of their plants judged by the same
protection rule -- perfect labels *and* perfect segmentation (no plant merges with a neighbour).  What it still
misses is lost in measuring a plant from its returns (few returns, the sides the sensors never see); what the
oracle misses beyond it is lost in clustering (touching plants merged, a weed swallowed by a crop plant).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from weedseg_ros.core.labels import CROP, WEED
from weedseg_ros.core.plant_map import PLANT_DTYPE, VOXEL_DTYPE, PlantMap, treatable_weeds
from weedseg_ros.errors import BagError, ConfigError, WeedsegError
from weedseg_ros.graph import absolute

__all__ = ["MappedDrive", "SimulatedTruth", "map_recording", "map_drives", "simulated_truth", "score_plants",
           "WHOLE_DRIVE", "LABEL_SOURCES", "truth_labelled", "published_drive", "plants_from_cloud", "InstanceReturns",
           "InstanceMaps", "MISS_REASONS", "plant_table", "missed_summary", "missed_key", "passed_summary", "targets_summary"]

#: what a plant map can be fed: the classifier's labels (the node's map), the simulator's (the oracle), or the
#: simulator's labels plant by plant (the instance oracle, :class:`InstanceMaps`)
LABEL_SOURCES = ("classifier", "truth", "instances")

#: why a treatable weed was not found (module docstring), in the order they are tested
MISS_REASONS = ("not reported", "called crop", "off centre", "near crop", "unsure")

#: plant_mapper parameters that keep the whole drive in the map (export): nothing is forgotten.
WHOLE_DRIVE = {"window_radius": 1000.0, "forget_after": 86400.0, "max_voxels": 50_000_000}


@dataclasses.dataclass
class MappedDrive:
    """What the plant mapper reported over a recording."""

    stamps: list[int]
    plants: list[np.ndarray]  # per frame, PLANT_DTYPE
    voxels: np.ndarray  # the final map (core.plant_map.VOXEL_DTYPE)
    instance_points: dict[int, int]  # gt_instance -> observed classified returns (InstanceReturns)
    crop_protection_radius: float
    drops: dict[str, int]

    def last_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Every id's last reported state (``PLANT_DTYPE``) and the stamp of that frame."""
        last: dict[int, tuple[int, np.ndarray]] = {}
        for stamp, plants in zip(self.stamps, self.plants):
            for row in plants:
                last[int(row["id"])] = (stamp, row)
        rows = np.array([r for _, r in last.values()], PLANT_DTYPE) if last else np.zeros(0, PLANT_DTYPE)
        return rows, np.array([s for s, _ in last.values()], np.int64)


def map_recording(bag_dir: str | Path, model: Any, *, param_files: Sequence[str | Path] | None = None,
                  namespace: str = "/", plant_mapper: Mapping[str, Any] | None = None,
                  max_frames: int | None = None, labels: str = "classifier") -> MappedDrive:
    """Run the graph with ``model`` over ``bag_dir``; ``plant_mapper`` overrides that node's parameters;
    ``labels`` is the plant map's label source (``LABEL_SOURCES``)."""
    return map_drives(bag_dir, model, param_files=param_files, namespace=namespace, plant_mapper=plant_mapper,
                      max_frames=max_frames, sources=(labels,))[labels]


def map_drives(bag_dir: str | Path, model: Any, *, param_files: Sequence[str | Path] | None = None,
               namespace: str = "/", plant_mapper: Mapping[str, Any] | None = None, max_frames: int | None = None,
               sources: Sequence[str] = ("classifier",)) -> dict[str, MappedDrive]:
    """One run of the graph over ``bag_dir`` feeding a plant map per label source (``LABEL_SOURCES``; the
    ``"classifier"`` map is the node's own, every map has the plant mapper's configuration): the drive of each."""
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, param_files_for, run_recording

    unknown = sorted(set(sources) - set(LABEL_SOURCES))
    if unknown or not sources:
        raise ConfigError(f"label sources {list(sources)}: each must be one of {LABEL_SOURCES}")
    files = param_files_for(bag_dir, param_files)
    overrides = {"plant_mapper": dict(plant_mapper)} if plant_mapper else None
    graph = OfflineGraph(GraphParameters.from_files(files, overrides, namespace=namespace), model=model)
    oracle = PlantMap(graph.plant_map.config) if "truth" in sources else None
    instance_maps = InstanceMaps(graph.plant_map.config) if "instances" in sources else None
    stamps, returns = [], InstanceReturns()
    plants: dict[str, list[np.ndarray]] = {source: [] for source in LABEL_SOURCES}
    oracle_drops: dict[str, int] = {}
    for result in run_recording(bag_dir, graph=graph, max_frames=max_frames):
        stamps.append(result.stamp_ns)
        plants["classifier"].append(result.plants if result.plants is not None else np.zeros(0, PLANT_DTYPE))
        returns.add(result.classified)
        if oracle is not None or instance_maps is not None:  # the node's map sees the classifier's cloud
            oracle_cloud = truth_labelled(result.classified)
        if oracle is not None:  # the oracle's the truth in it
            _update_counting_drops(oracle, oracle_cloud, result.stamp_ns, oracle_drops)
            plants["truth"].append(oracle.plants)
        if instance_maps is not None:
            instance_maps.update(oracle_cloud, result.stamp_ns)
            plants["instances"].append(instance_maps.plants())
    if not stamps:
        raise BagError(f"the graph classified no frame of {bag_dir}")
    maps = {"classifier": (graph.plant_map, dict(graph.drops)), "truth": (oracle, oracle_drops),
            "instances": (instance_maps, instance_maps.drops if instance_maps is not None else {})}
    counts = returns.counts()
    return {source: MappedDrive(stamps, plants[source], maps[source][0].voxels(), counts,
                                graph.plant_map.config.crop_protection_radius, maps[source][1]) for source in sources}


class InstanceMaps:
    """One :class:`PlantMap` (``config``) per true plant: :meth:`update` feeds each CROP / WEED ``gt_instance``
    of a truth-labelled cloud (:func:`truth_labelled`) its own returns only; :meth:`plants` is the union of the
    maps' plants (ids ``gt_instance * 65536 + the map's id``), judged by the crop-protection rule as one map's
    plants are; :meth:`voxels` the union of their voxels.  Refused clouds count in ``drops`` by reason."""

    def __init__(self, config: Any) -> None:
        self.config = config
        self.maps: dict[int, Any] = {}
        self.drops: dict[str, int] = {}

    def update(self, cloud: np.ndarray, stamp_ns: int) -> None:
        flat = cloud.reshape(-1)
        if "gt_instance" not in (flat.dtype.names or ()):
            raise BagError(f"the instance oracle needs a classified cloud with gt_instance; fields {list(flat.dtype.names or ())}")
        instance = np.asarray(flat["gt_instance"]).astype(np.int64)
        plant = np.isin(np.asarray(flat["label"]), (CROP, WEED))
        order = np.argsort(instance[plant], kind="stable")
        rows = np.flatnonzero(plant)[order]
        ids, starts = np.unique(instance[rows], return_index=True)
        for gid, part in zip(ids.tolist(), np.split(rows, starts[1:])):
            _update_counting_drops(self.maps.setdefault(int(gid), PlantMap(self.config)), flat[part], stamp_ns,
                                   self.drops)

    def plants(self) -> np.ndarray:
        parts = []
        for gid, plant_map in self.maps.items():
            own = plant_map.plants.copy()
            own["id"] = gid * 65536 + own["id"].astype(np.int64)
            parts.append(own)
        union = np.concatenate(parts) if parts else np.zeros(0, PLANT_DTYPE)
        return treatable_weeds(union, self.config.crop_protection_radius, self.config.min_target_confidence)

    def voxels(self) -> np.ndarray:
        parts = [plant_map.voxels() for plant_map in self.maps.values()]
        return np.concatenate(parts) if parts else np.zeros(0, VOXEL_DTYPE)


def _update_counting_drops(plant_map: PlantMap, cloud: np.ndarray, stamp_ns: int, drops: dict[str, int]) -> None:
    """``plant_map.update(cloud, stamp_ns)``; a cloud it refuses (as the node's map would) counts in ``drops``
    by reason."""
    from weedseg_ros.core.stages.reports import drop_reason

    try:
        plant_map.update(cloud, stamp_ns)
    except WeedsegError as err:
        drops[drop_reason(err)] = drops.get(drop_reason(err), 0) + 1


def truth_labelled(classified: np.ndarray) -> np.ndarray:
    """A classified cloud with the simulator's ``gt_label`` as ``label`` and confidence 1 (every other field,
    ``n_obs`` and ``point_id`` among them, unchanged); :class:`BagError` without ``gt_label``."""
    names = classified.dtype.names or ()
    if "gt_label" not in names or "label" not in names or "confidence" not in names:
        raise BagError(f"oracle labels need a classified cloud with gt_label (a simulated recording); fields {list(names)}")
    out = classified.copy()
    out["label"] = np.asarray(classified["gt_label"]).astype(out.dtype["label"], casting="unsafe")
    out["confidence"] = 1.0
    return out


class InstanceReturns:
    """The observed classified returns of each ``gt_instance`` over a drive, each return once: a return sits in
    up to ``max_scans`` consecutive clouds, known by its ``point_id`` (a cloud without ``point_id`` counts all
    its observed rows); clouds without ``gt_instance`` add nothing."""

    def __init__(self) -> None:
        self._keys: list[np.ndarray] = []  # int64 gt_instance << 32 | point_id
        self._rows: dict[int, int] = {}

    def add(self, classified: np.ndarray) -> None:
        cloud = classified.reshape(-1)
        names = cloud.dtype.names or ()
        if "gt_instance" not in names:
            return
        observed = cloud["n_obs"] > 0 if "n_obs" in names else (
            cloud["visible"] != 0 if "visible" in names else np.ones(cloud.size, bool))
        instance = np.asarray(cloud["gt_instance"])[observed].astype(np.int64)
        if "point_id" in names:
            self._keys.append((instance << 32) | np.asarray(cloud["point_id"])[observed].astype(np.int64))
            if len(self._keys) >= 64:
                self._keys = [np.unique(np.concatenate(self._keys))]
            return
        for i, k in zip(*(v.tolist() for v in np.unique(instance, return_counts=True))):
            self._rows[i] = self._rows.get(i, 0) + k

    def counts(self) -> dict[int, int]:
        """gt_instance -> observed returns."""
        out = dict(self._rows)
        if self._keys:
            ids, n = np.unique(np.unique(np.concatenate(self._keys)) >> 32, return_counts=True)
            for i, k in zip(ids.tolist(), n.tolist()):
                out[i] = out.get(i, 0) + k
        return out


def plants_from_cloud(rows: np.ndarray) -> np.ndarray:
    """``/weedseg/plants`` rows (``PLANT_CLOUD_DTYPE``, stamps in seconds) in the core form (``PLANT_DTYPE``, ns)."""
    rows = rows.reshape(-1)
    out = np.zeros(rows.size, PLANT_DTYPE)
    for name in PLANT_DTYPE.names:
        if name in ("first_seen", "last_seen"):
            out[name] = np.rint(np.asarray(rows[name], np.float64) * 1e9).astype(np.int64)
        else:
            out[name] = rows[name]
    return out


def published_drive(plant_clouds: Sequence[tuple[int, np.ndarray]], classified: Sequence[np.ndarray],
                    crop_protection_radius: float) -> MappedDrive:
    """What a subscriber received: ``(stamp_ns, /weedseg/plants rows)`` per message and the classified clouds
    (their observed returns per ``gt_instance``) as a :class:`MappedDrive` (no voxels) for :func:`score_plants`."""
    returns = InstanceReturns()
    for cloud in classified:
        returns.add(cloud)
    ordered = sorted(plant_clouds, key=lambda item: item[0])
    return MappedDrive([s for s, _ in ordered], [plants_from_cloud(rows) for _, rows in ordered],
                       np.zeros(0, VOXEL_DTYPE), returns.counts(), crop_protection_radius, {})


@dataclasses.dataclass
class SimulatedTruth:
    """The simulated field's plants (field frame) and the odometry drift over the drive."""

    instances: np.ndarray  # sim.field.INSTANCE_DTYPE
    stamps: np.ndarray  # int64 ns, where both odometry and the true pose are known
    odom_xyyaw: np.ndarray  # (n, 3)
    true_xyyaw: np.ndarray  # (n, 3)
    camera_x: float = float("inf")  # the camera's mount ahead of base_link [m] (inf: every plant counts as passed)

    def passed_camera(self, xy: np.ndarray) -> np.ndarray:
        """Per field-frame point (n, 2): whether it came at or behind the camera's mount (``camera_x`` in
        base_link's x, the true poses) during the recording."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if xy.shape[0] == 0 or self.true_xyyaw.shape[0] == 0:
            return np.zeros(xy.shape[0], bool)
        x, y, yaw = (self.true_xyyaw[:, k][None, :] for k in range(3))
        ahead = np.cos(yaw) * (xy[:, 0:1] - x) + np.sin(yaw) * (xy[:, 1:2] - y)  # (points, poses) in base_link x
        return ahead.min(axis=1) <= self.camera_x

    def to_odom(self, stamp_ns: int, xy: np.ndarray) -> np.ndarray:
        """Field-frame points (n, 2) in odom at ``stamp_ns``: ``T_odom_base(t) @ inv(T_field_base(t))`` (planar)."""
        k = int(np.clip(np.searchsorted(self.stamps, stamp_ns), 0, self.stamps.size - 1))
        ox, oy, oyaw = self.odom_xyyaw[k]
        tx, ty, tyaw = self.true_xyyaw[k]
        d = np.asarray(xy, np.float64) - [tx, ty]
        c, s = np.cos(-tyaw), np.sin(-tyaw)
        body = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])
        c, s = np.cos(oyaw), np.sin(oyaw)
        return np.column_stack([c * body[:, 0] - s * body[:, 1] + ox, s * body[:, 0] + c * body[:, 1] + oy])


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def simulated_truth(bag_dir: str | Path) -> SimulatedTruth:
    """The plant table and drift of a simulated recording (:class:`BagError` for a recording of a real field)."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.geometry import odometry_to_matrix, pose_to_matrix
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.sim.config import config_from_dict
    from weedseg_ros.sim.field import generate_field

    sim_json = Path(bag_dir) / "sim_config.json"
    if not sim_json.is_file():
        raise BagError(f"{bag_dir} has no sim_config.json: plant-level scores need a simulated recording")
    config = config_from_dict(json.loads(sim_json.read_text()))
    field = generate_field(config.field)
    odom: dict[int, tuple[float, float, float]] = {}
    true: dict[int, tuple[float, float, float]] = {}
    odom_topic, true_pose_topic = absolute("odom"), absolute("true_pose")
    with BagReader(bag_dir) as reader:
        for message in reader.messages([odom_topic, true_pose_topic]):
            msg = reader.decode(message)
            if message.topic == odom_topic:
                stamp, T = odometry_to_matrix(msg)
                odom[stamp] = (T[0, 3], T[1, 3], _yaw(T))
            else:
                T = pose_to_matrix(msg)
                true[stamp_to_ns(msg.header.stamp)] = (T[0, 3], T[1, 3], _yaw(T))
    common = np.array(sorted(set(odom) & set(true)), np.int64)
    if common.size == 0:
        raise BagError(f"{bag_dir} has no {odom_topic} and {true_pose_topic} at the same stamps")
    return SimulatedTruth(field.instances, common, np.array([odom[s] for s in common.tolist()]),
                          np.array([true[s] for s in common.tolist()]), camera_x=float(config.camera.mount[0]))


def _distances(truth: SimulatedTruth, rows: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(rows, table) ground-plane distances of reported plants to true plants, each report against the truth
    moved into odom at the report's ``last_seen`` (its newest evidence: where odometry placed it)."""
    out = np.full((rows.size, table.size), np.inf)
    if rows.size == 0 or table.size == 0:
        return out
    xy = np.column_stack([table["x"], table["y"]])
    stamps = rows["last_seen"].astype(np.int64)
    for stamp in np.unique(stamps).tolist():
        k = np.flatnonzero(stamps == stamp)
        c = truth.to_odom(int(stamp), xy)
        out[k] = np.hypot(rows["x"][k, None] - c[None, :, 0], rows["y"][k, None] - c[None, :, 1])
    return out


def score_plants(drive: MappedDrive, truth: SimulatedTruth, *, match_distance: float = 0.03,
                 min_points: int = 10) -> dict[str, Any]:
    """The plant-level figures of the module docstring, and a per-plant table (list of dicts)."""
    inst = truth.instances
    plant = np.isin(inst["label"], (CROP, WEED))
    seen = np.array([drive.instance_points.get(int(i), 0) >= min_points for i in inst["id"]])
    crops, weeds = inst[plant & (inst["label"] == CROP)], inst[plant & (inst["label"] == WEED)]
    protect = drive.crop_protection_radius
    if crops.size:
        clear = np.hypot(weeds["x"][:, None] - crops["x"][None, :], weeds["y"][:, None] - crops["y"][None, :]) - crops["radius"][None, :]
        truly_treatable = clear.min(axis=1) >= protect + weeds["radius"]
    else:
        truly_treatable = np.ones(weeds.size, bool)
    seen_weed = seen[plant & (inst["label"] == WEED)]
    seen_crop = seen[plant & (inst["label"] == CROP)]
    gt = inst[plant]
    ids_of: dict[int, set[int]] = {}
    for plants in drive.plants:
        if plants.size == 0:
            continue
        d = _distances(truth, plants, gt)
        nearest = np.argmin(d, axis=1)
        ok = d[np.arange(plants.size), nearest] <= np.maximum(match_distance, gt["radius"][nearest])
        for i, pid in zip(nearest[ok].tolist(), plants["id"][ok].tolist()):
            ids_of.setdefault(int(gt["id"][i]), set()).add(int(pid))
    last, _ = drive.last_states()
    is_target, is_weed = last["treatable"] != 0, last["label"] == WEED
    targets = last[is_target]
    d_last = _distances(truth, last, weeds)  # every report's last state x weeds
    dt = d_last[is_target]  # targets x weeds
    hit_weed = (dt <= np.maximum(match_distance, weeds["radius"])[None, :]).any(axis=1) if weeds.size else np.zeros(targets.size, bool)
    near = dt <= match_distance
    found = near.any(axis=0) if targets.size else np.zeros(weeds.size, bool)
    errors = dt.min(axis=0)[found] if targets.size else np.zeros(0)
    dc = _distances(truth, targets, crops)
    crop_hit = (dc <= (crops["radius"] + protect)[None, :]).any(axis=0) if targets.size else np.zeros(crops.size, bool)
    any_found = (d_last[is_weed] <= match_distance).any(axis=0) if is_weed.any() else np.zeros(weeds.size, bool)
    eligible = truly_treatable & seen_weed
    passed = truth.passed_camera(np.column_stack([weeds["x"], weeds["y"]]))
    missed = _miss_reasons(d_last, last, weeds["radius"], eligible & ~found, match_distance, protect)
    switches = [len(ids_of.get(int(i), ())) - 1 for i in gt["id"][seen[plant]] if ids_of.get(int(i))]
    table = []
    for k, w in enumerate(weeds):
        if seen_weed[k]:
            table.append({"gt_id": int(w["id"]), "class": "weed", "x": float(w["x"]), "y": float(w["y"]),
                          "radius": float(w["radius"]), "treatable_truth": bool(truly_treatable[k]),
                          "ids": sorted(ids_of.get(int(w["id"]), ())), "target": bool(found[k]),
                          "error_m": float(dt[:, k].min()) if found[k] else None, "missed": missed[k],
                          "passed_camera": bool(passed[k])})
    for k, c in enumerate(crops):
        if seen_crop[k]:
            table.append({"gt_id": int(c["id"]), "class": "crop", "x": float(c["x"]), "y": float(c["y"]),
                          "radius": float(c["radius"]), "treatable_truth": False,
                          "ids": sorted(ids_of.get(int(c["id"]), ())), "target": bool(crop_hit[k]), "error_m": None,
                          "missed": None, "passed_camera": None})

    def share(a: int, b: int) -> float | None:
        return a / b if b else None

    return {
        "treatable_weeds": int(eligible.sum()),
        "treatable_weeds_found": int((found & eligible).sum()),
        "treatable_found_rate": share(int((found & eligible).sum()), int(eligible.sum())),
        "treatable_weeds_passed": int((eligible & passed).sum()),
        "treatable_passed_found": int((found & eligible & passed).sum()),
        "treatable_passed_found_rate": share(int((found & eligible & passed).sum()), int((eligible & passed).sum())),
        "targets": int(targets.size),
        "false_strikes": int((~hit_weed).sum()),
        "false_strike_rate": share(int((~hit_weed).sum()), int(targets.size)),
        "crop_plants": int(seen_crop.sum()),
        "crop_plants_hit": int((crop_hit & seen_crop).sum()),
        "crop_hit_rate": share(int((crop_hit & seen_crop).sum()), int(seen_crop.sum())),
        "target_error_median_m": float(np.median(errors[eligible[found]])) if (found & eligible).any() else None,
        "id_switches_per_plant": float(np.mean(switches)) if switches else None,
        "weeds_seen": int(seen_weed.sum()),
        "weeds_found_any": int((any_found & seen_weed).sum()),
        "weeds_found_any_rate": share(int((any_found & seen_weed).sum()), int(seen_weed.sum())),
        "reported_plants": int(last.size),
        **{missed_key(reason): sum(m == reason for m in missed) for reason in MISS_REASONS},
        "table": table,
    }


def missed_key(reason: str) -> str:
    """The :func:`score_plants` key counting the treatable weeds missed for ``reason`` (``MISS_REASONS``)."""
    return "missed_" + reason.replace(" ", "_")


def _miss_reasons(distance: np.ndarray, last: np.ndarray, radius: np.ndarray, missed: np.ndarray,
                  match_distance: float, protect: float) -> list[str | None]:
    """Per true weed (columns of the (reports, weeds) centre ``distance``), the ``MISS_REASONS`` entry of each
    ``missed`` one from the report in ``last`` nearest its centre among those whose disc comes within
    max(``match_distance``, the weed's ``radius``) of it; None for the others."""
    out: list[str | None] = [None] * missed.size
    reach = last["radius"].astype(np.float64)[:, None] + np.maximum(match_distance, radius)[None, :]
    distance = np.where(distance <= reach, distance, np.inf)  # plants whose disc does not reach the weed: none
    for k in np.flatnonzero(missed).tolist():
        j = int(np.argmin(distance[:, k])) if last.size else -1
        if j < 0 or not np.isfinite(distance[j, k]):
            out[k] = "not reported"
        elif last["label"][j] == CROP:
            out[k] = "called crop"
        elif distance[j, k] > match_distance:
            out[k] = "off centre"
        elif float(last["distance_to_crop"][j]) < protect + float(last["radius"][j]):
            out[k] = "near crop"
        else:
            out[k] = "unsure"
    return out


def plant_table(score: Mapping[str, Any]) -> list[str]:
    """The per-plant table of a :func:`score_plants` result as Markdown lines."""
    def error(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.4f}"

    lines = ["| gt id | class | x | y | radius | treatable (truth) | camera passed | ids | target | error [m] | why missed |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['gt_id']} | {r['class']} | {r['x']:.3f} | {r['y']:.3f} | {r['radius']:.3f} | {r['treatable_truth']} | "
              f"{'' if r['passed_camera'] is None else r['passed_camera']} | {r['ids']} | {r['target']} | "
              f"{error(r['error_m'])} | {r['missed'] or ''} |" for r in score["table"]]
    return lines


def targets_summary(score: Mapping[str, Any]) -> str:
    """Treatable weeds found (of all, of those the camera passed over), false strikes and crop plants hit, in
    one line ("treatable weeds found 13/26 (passed by the camera 11/24), false strikes 1/16, crop plants hit 0/14")."""
    return (f"treatable weeds found {score['treatable_weeds_found']}/{score['treatable_weeds']} (passed by the camera "
            f"{score['treatable_passed_found']}/{score['treatable_weeds_passed']}), false strikes "
            f"{score['false_strikes']}/{score['targets']}, crop plants hit {score['crop_plants_hit']}/{score['crop_plants']}")


def passed_summary(score: Mapping[str, Any]) -> str:
    """The treatable weeds the camera passed over and how many of them were found, in words."""
    return (f"of them passed over by the camera {score['treatable_passed_found']}/{score['treatable_weeds_passed']} "
            f"found (the others were still ahead of it when the recording ended)")


def missed_summary(score: Mapping[str, Any]) -> str:
    """The ``missed_<reason>`` counts of a :func:`score_plants` result in words ("2 not reported, 1 near crop")."""
    return ", ".join(f"{count} {reason}" for reason in MISS_REASONS if (count := score[missed_key(reason)])) or "none"
