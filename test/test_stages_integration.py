"""IntegrationStage / ColourisationStage odometry handling: clock jumps, glitched stamps, 6-DoF odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from weedseg_ros.core.colourise import ColouriserConfig
from weedseg_ros.core.integrator import IntegratorConfig
from weedseg_ros.core.stages.colourisation import ColourisationStage, ColourisationWaitConfig, SyncConfig
from weedseg_ros.core.stages.integration import IntegrationStage, IntegrationWaitConfig
from weedseg_ros.core.stages.odometry import OdometryConfig
from weedseg_ros.core.transforms import make_transform, planar_transform, rotation_from_rpy
from weedseg_ros.errors import InputRejected

MS = 1_000_000
S0 = 1_700_000_000 * 1_000_000_000
WIDE = IntegratorConfig(x_min=-100.0, x_max=100.0, y_min=-100.0, y_max=100.0)


class Events:
    """Collects a stage's drops and warnings by reason."""

    def __init__(self) -> None:
        self.drops: list[str] = []
        self.warnings: list[str] = []

    def drop(self, reason: str, detail: str) -> None:
        self.drops.append(reason)

    def warn(self, reason: str, text: str) -> None:
        self.warnings.append(reason)


def _stage(events: Events, **integrator) -> IntegrationStage:
    config = IntegratorConfig(**{**WIDE.__dict__, **integrator})
    return IntegrationStage(config, OdometryConfig(), IntegrationWaitConfig(point_time_field=""),
                            on_drop=events.drop, on_warning=events.warn)


def _cloud(xs=(1.0, 2.0, 3.0)) -> np.ndarray:
    cloud = np.zeros(len(xs), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    cloud["x"] = xs
    return cloud


def test_a_scan_after_a_clock_jump_waits_for_the_new_timelines_odometry() -> None:
    events = Events()
    stage = _stage(events)
    for k in range(251):  # run 1: driving +x at 1 m/s for 5 s
        stage.add_odometry(S0 + k * 20 * MS, planar_transform(k * 0.02, 0.0, 0.0))
    for k in range(1, 50):
        stage.add_scan(S0 + k * 100 * MS, _cloud())
    for k in range(51, 54):  # beyond the odometry: waiting
        assert stage.add_scan(S0 + k * 100 * MS, _cloud()) == []
    # A simulator reset to t = 0.5 s arrives before any odometry of the new run: it must not be placed with run 1's
    # pose at 0.5 s (x = 0.5); the three waiting scans are dropped and counted.
    assert stage.add_scan(S0 + 500 * MS, _cloud()) == []
    assert events.warnings == ["clock_jump"] and events.drops == ["clock_jumped"] * 3
    ready = []
    for k in range(20, 30):  # run 2: standing at the origin
        ready += stage.add_odometry(S0 + k * 20 * MS, planar_transform(0.0, 0.0, 0.0))
    assert [stamp for stamp, _ in ready] == [S0 + 500 * MS]
    np.testing.assert_allclose(np.sort(ready[0][1]["x"]), [1.0, 2.0, 3.0], atol=1e-6)


def test_a_glitched_odometry_stamp_is_counted_and_keeps_the_buffer() -> None:
    events = Events()
    stage = _stage(events, max_scans=50)
    sizes, newest_x = [], []
    for k in range(30):  # driving +x at 1 m/s
        if k == 20:  # one odometry message stamped an hour ahead, with a pose far away
            stage.add_odometry(S0 + 3600 * 1000 * MS, planar_transform(100.0, 0.0, 0.0))
        for j in range(5):
            t = (k * 100 + j * 20) / 1000
            stage.add_odometry(S0 + int(round(t * 1e9)), planar_transform(t, 0.0, 0.0))
        out = stage.add_scan(S0 + k * 100 * MS + 10 * MS, _cloud([0.5]))
        sizes.append(out[-1][1].size if out else 0)
        if out:
            cloud = out[-1][1]
            newest_x.append(float(cloud["x"][np.argmin(cloud["age"])]))
    assert sizes == list(range(1, 31))  # no scan lost, nothing restarted
    np.testing.assert_allclose(newest_x, 0.5 + 0.1 * np.arange(30) + 0.01, atol=1e-5)  # each at its own pose
    assert events.drops == ["odometry_stamp_glitch"] and "clock_jump" not in events.warnings


def test_six_dof_odometry_is_used_planar_and_reported() -> None:
    events = Events()
    stage = _stage(events)
    tilted = make_transform(rotation_from_rpy(0.0, math.radians(-5.0), 0.3), np.array([1.0, 2.0, 0.3]))
    stage.add_odometry(S0, tilted)
    stage.add_odometry(S0 + 20 * MS, tilted)
    [(_, out)] = stage.add_scan(S0 + 10 * MS, _cloud([6.0]))
    # A levelled ground point 6 m ahead stays on the ground: the pose corrector already took out pitch and z.
    np.testing.assert_allclose([out["x"][0], out["y"][0], out["z"][0]],
                               [1.0 + 6.0 * math.cos(0.3), 2.0 + 6.0 * math.sin(0.3), 0.0], atol=1e-5)
    stage.add_odometry(S0 + 40 * MS, tilted)
    assert events.warnings == ["odometry_not_planar"]  # a property of the source: reported once, not per message


def _colourisation_stage(events: Events) -> ColourisationStage:
    def unused(item):
        raise AssertionError("decode called")

    return ColourisationStage(
        ColouriserConfig(), SyncConfig(), OdometryConfig(), ColourisationWaitConfig(), np.eye(4),
        decode_cloud=unused, decode_image=unused, decode_camera=unused, on_drop=events.drop, on_warning=events.warn)


def test_the_colourisation_stage_forgets_old_odometry_and_counts_waiting_sets_on_a_clock_jump() -> None:
    events = Events()
    stage = _colourisation_stage(events)
    for k in range(100):
        stage.add_odometry(S0 + k * 20 * MS, planar_transform(k * 0.02, 0.0, 0.0))
    stage.add_ground(S0, np.eye(4))
    for k in range(20, 24):  # sets whose image is newer than the odometry wait for it
        for index in range(3):
            stage._add(index, S0 + k * 100 * MS, object())
    waiting = len(stage.waiting)
    assert waiting >= 1
    stage.add_cloud(S0 + 100 * MS, object())  # the cloud clock jumps back by 2.2 s
    assert "clock_jump" in events.warnings and len(stage.history) == 0
    assert events.drops.count("clock_jumped") == waiting and not stage.waiting
    for k in range(2, 6):  # the new timeline goes on: no further jumps on any input
        for index in range(3):
            stage._add(index, S0 + k * 100 * MS, object())
    assert events.warnings.count("clock_jump") == 1


def test_the_colourisation_stage_refuses_an_input_older_than_its_stream() -> None:
    events = Events()
    stage = _colourisation_stage(events)
    stage.add_cloud(S0 + 200 * MS, object())
    stage.add_cloud(S0 + 200 * MS, object())  # an equal stamp is the approximate-time policy's to match
    with pytest.raises(InputRejected) as refused:
        stage.add_cloud(S0 + 100 * MS, object())
    assert refused.value.reason == "out_of_order" and events.drops == [] and events.warnings == []


def test_a_bug_raised_by_a_waiting_scan_leaves_the_queue_so_the_scans_behind_it_go_on() -> None:
    events = Events()
    stage = _stage(events)
    for k in range(3):
        assert stage.add_scan(S0 + k * 100 * MS, _cloud()) == []  # all wait for odometry
    placed = stage._integrate
    calls = []

    def buggy_once(cloud, stamp_ns, times):
        calls.append(stamp_ns)
        if len(calls) == 1:
            raise KeyError("a bug")
        return placed(cloud, stamp_ns, times)

    stage._integrate = buggy_once
    with pytest.raises(KeyError):
        stage.add_odometry(S0, planar_transform(0.0, 0.0, 0.0))
    assert [stamp for stamp, *_ in stage.waiting] == [S0 + 100 * MS, S0 + 200 * MS]  # the failing head is gone
    ready = stage.add_odometry(S0 + 300 * MS, planar_transform(0.0, 0.0, 0.0))
    assert [stamp for stamp, _ in ready] == [S0 + 100 * MS, S0 + 200 * MS]


def test_exact_stamp_pairs_evict_per_stream():
    from weedseg_ros.core.stages.pairing import ExactStampPairs

    pairs = ExactStampPairs(capacity=2)
    assert pairs.add(1, 10, "image 10") == (None, ([], []))
    assert pairs.add(1, 20, "image 20") == (None, ([], []))
    assert pairs.add(1, 30, "image 30") == (None, ([], [(10, "image 10")]))  # beyond the capacity: the oldest goes
    assert pairs.add(0, 5, "cloud 5") == (None, ([], []))
    assert pairs.add(0, 5, "cloud 5 again") == (None, ([(5, "cloud 5")], []))  # an equal stamp replaces the waiting one
    # A completed pair discards what is older on both streams: cloud 5 and image 20 can never pair now.
    assert pairs.add(0, 30, "cloud 30") == (("cloud 30", "image 30"), ([(5, "cloud 5 again")], [(20, "image 20")]))
    assert len(pairs) == 0


def test_classification_stage_applies_the_plant_vote_and_unknown_below():
    """The stage runs what the classifier node and the offline runner configure: the plant-object vote
    (``smoothing.component_radius``) and ``unknown_below``."""
    from weedseg_ros.core.classifier import KMeansClassifier
    from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
    from weedseg_ros.core.model_file import TrainedModel
    from weedseg_ros.core.smoothing import SmoothingConfig
    from weedseg_ros.core.stages.classification import ClassificationConfig, ClassificationStage

    model = TrainedModel(KMeansClassifier(np.array([[0.0], [1.0], [2.0]]), np.array([SOIL, CROP, WEED])), ("f",))
    # A crop plant: 20 points 1 cm apart, three of which look like weed; and a separate weed 0.5 m away.
    cloud = np.zeros(25, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("f", "<f4")])
    cloud["x"][:20] = np.arange(20) * 0.01
    cloud["f"][:20] = 1.0
    cloud["f"][[5, 6, 12]] = 2.0
    cloud["x"][20:], cloud["f"][20:] = 0.5 + np.arange(5) * 0.01, 2.0
    voting = ClassificationStage(model, ClassificationConfig(), SmoothingConfig(component_radius=0.03))
    _, labels = voting.classify(cloud)
    assert np.all(labels[:20] == CROP) and np.all(labels[20:] == WEED)
    plain = ClassificationStage(model, ClassificationConfig(), SmoothingConfig(component_radius=0.0))
    _, labels = plain.classify(cloud)
    assert np.all(labels[[5, 6, 12]] == WEED)
    ambiguous = cloud.copy()
    ambiguous["f"][20:] = 1.5  # midway between crop and weed
    strict = ClassificationStage(model, ClassificationConfig(unknown_below=0.9), SmoothingConfig(component_radius=0.0))
    classified, labels = strict.classify(ambiguous)
    assert np.all(labels[20:] == UNKNOWN) and np.all(labels[:5] == CROP)
    assert np.all(classified["confidence"][20:] < 0.9)


def _tagged(tag: int) -> np.ndarray:
    """One point 1 m ahead of base_footprint whose ``tag`` field names the scan."""
    cloud = np.zeros(1, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("tag", "u2")])
    cloud["x"], cloud["tag"] = 1.0, tag
    return cloud


def test_a_scan_waiting_longer_than_max_wait_is_dropped_and_never_placed() -> None:
    """``max_wait``: a scan waiting for odometry is dropped (``odometry_wait_timeout``) once a scan more than
    ``max_wait`` newer arrived; the younger ones keep waiting and are placed at their own stamps."""
    events = Events()
    stage = IntegrationStage(WIDE, OdometryConfig(max_gap=0.0),
                             IntegrationWaitConfig(wait_queue_size=10, max_wait=0.25, point_time_field=""),
                             on_drop=events.drop, on_warning=events.warn)
    assert stage.add_odometry(S0, planar_transform(0.0, 0.0, 0.0)) == []
    for tag, ms in ((1, 100), (2, 200), (3, 350)):  # 350: exactly max_wait after scan 1, which still waits
        assert stage.add_scan(S0 + ms * MS, _tagged(tag)) == []
    assert [stamp for stamp, *_ in stage.waiting] == [S0 + 100 * MS, S0 + 200 * MS, S0 + 350 * MS]
    assert events.drops == []
    assert stage.add_scan(S0 + 400 * MS, _tagged(4)) == []  # 300 ms after scan 1: it is given up
    assert events.drops == ["odometry_wait_timeout"]
    assert [stamp for stamp, *_ in stage.waiting] == [S0 + 200 * MS, S0 + 350 * MS, S0 + 400 * MS]
    # Odometry catches up (1 m/s along x): the waiting scans are placed with the pose at their own stamps ...
    ready = stage.add_odometry(S0 + 500 * MS, planar_transform(0.5, 0.0, 0.0))
    assert [stamp for stamp, _ in ready] == [S0 + 200 * MS, S0 + 350 * MS, S0 + 400 * MS]
    last = ready[-1][1]
    np.testing.assert_allclose([float(last["x"][last["tag"] == tag][0]) for tag in (2, 3, 4)], [1.2, 1.35, 1.4], atol=1e-5)
    # ... and the timed-out scan never is, although odometry for its stamp is there now.
    assert not np.any(last["tag"] == 1)
    assert events.drops == ["odometry_wait_timeout"] and events.warnings == []


def test_the_coloured_cloud_keeps_the_points_an_earlier_image_saw_and_drops_the_never_seen() -> None:
    """With drop_invalid a point seen once stays in the coloured cloud (visible 0) while it is in the buffer,
    so the classified cloud keeps its label after it left the image; a cloud without ids keeps what is visible."""
    from weedseg_ros.core.camera import PinholeCamera

    camera = PinholeCamera.from_intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    image = np.zeros((480, 640, 3), np.uint8)

    def frame(stage, point_ids, in_view):
        """Points 1 m in front of the camera (optical frame = odom), in the image where ``in_view``."""
        cloud = np.zeros(len(point_ids), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("point_id", "u4")])
        cloud["point_id"] = point_ids
        cloud["x"] = np.where(in_view, 0.0, 5.0)  # 5 m sideways at 1 m depth: outside the image
        cloud["z"] = 1.0
        return stage.colouriser.colourise(cloud, image, camera, np.eye(4), select=stage_select(stage, cloud))

    def stage_select(stage, cloud):
        return lambda visible: stage.seen.update(cloud["point_id"], visible)

    def unused(item):
        raise AssertionError("decode called")

    stage = ColourisationStage(
        ColouriserConfig(drop_invalid=True, occlusion_test=False), SyncConfig(), OdometryConfig(),
        ColourisationWaitConfig(), np.eye(4), decode_cloud=unused, decode_image=unused, decode_camera=unused)
    first = frame(stage, [1, 2, 3], [True, False, False])
    assert first["point_id"].tolist() == [1] and first["visible"].tolist() == [1]
    second = frame(stage, [1, 2, 3, 4], [False, True, False, False])
    assert second["point_id"].tolist() == [1, 2] and second["visible"].tolist() == [0, 1]
    plain = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    plain["x"], plain["z"] = [0.0, 5.0, 0.0], 1.0
    kept = stage.colouriser.colourise(plain, image, camera, np.eye(4))  # no ids: drop_invalid as it was
    assert kept.size == 2 and "visible" not in kept.dtype.names


def _drive_odometry(stage: IntegrationStage, speed: float = 2.0) -> None:
    for k in range(60):  # driving +x at ``speed`` for 1.2 s
        stage.add_odometry(S0 + k * 20 * MS, planar_transform(speed * k * 0.02, 0.0, 0.0))


def test_the_default_point_time_field_reads_each_driver_and_says_once_when_a_scan_has_none() -> None:
    """``point_time_field: auto``: a velodyne ``time`` [s], an ouster ``t`` [ns] and a livox ``timestamp`` (absolute
    ns) sweep of a wall at x = 5 seen while driving at 2 m/s all come out on the wall; a cloud with no time field
    is placed at its stamp, said once; before, the default ``time`` refused the ouster and livox scans."""
    n = 100
    offsets = np.linspace(0.0, 0.099, n)
    xyz = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    layouts = {"time": "<f4", "t": "<u4", "timestamp": "<f8"}
    for k, (field, kind) in enumerate(layouts.items()):
        events = Events()
        stage = IntegrationStage(WIDE, OdometryConfig(), IntegrationWaitConfig(), on_drop=events.drop,
                                 on_warning=events.warn)
        _drive_odometry(stage)
        stamp = S0 + (100 + k * 200) * MS
        cloud = np.zeros(n, xyz + [(field, kind)])
        cloud["x"] = 5.0 - 2.0 * ((stamp - S0) * 1e-9 + offsets)  # the wall from the robot at each point's time
        cloud[field] = {"time": offsets, "t": np.rint(offsets * 1e9), "timestamp": stamp + np.rint(offsets * 1e9)}[field]
        [(_, placed)] = stage.add_scan(stamp, cloud)
        np.testing.assert_allclose(placed["x"], 5.0, atol=1e-5, err_msg=field)
        assert events.drops == [] and events.warnings == [], field
    events = Events()
    stage = IntegrationStage(WIDE, OdometryConfig(), IntegrationWaitConfig(), on_drop=events.drop, on_warning=events.warn)
    _drive_odometry(stage)
    for k in range(3):
        [(_, placed)] = stage.add_scan(S0 + (100 + 100 * k) * MS, _cloud())
        newest = placed[placed["age"] == 0.0]  # at the pose of its header stamp
        np.testing.assert_allclose(np.sort(newest["x"]), np.array([1.0, 2.0, 3.0]) + 0.2 * (k + 1), atol=1e-6)
    assert events.warnings == ["no_point_time"] and events.drops == []


def test_a_time_field_in_impossible_units_is_dropped_as_such_not_blamed_on_odometry() -> None:
    """A livox ``timestamp`` (absolute) read as relative, as an explicit ``point_time_relative: true`` says, put
    every point ~1.7e9 s in the future: each scan waited for odometry and went as ``odometry_wait_overflow``.
    It is a ``point_time_units`` drop now, and so is a velodyne ``time`` in milliseconds under ``auto``."""
    explicit = IntegrationWaitConfig(point_time_field="timestamp", point_time_unit="ns", point_time_relative=True)
    for wait, field, scale in ((explicit, "timestamp", None), (IntegrationWaitConfig(), "time", 1e3)):
        events = Events()
        stage = IntegrationStage(WIDE, OdometryConfig(), wait, on_drop=events.drop, on_warning=events.warn)
        _drive_odometry(stage)
        for k in range(1, 5):
            stamp = S0 + k * 100 * MS
            cloud = np.zeros(10, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), (field, "<f8")])
            offsets = np.linspace(0.0, 0.09, 10)
            cloud[field] = stamp + np.rint(offsets * 1e9) if scale is None else offsets * scale
            assert stage.add_scan(stamp, cloud) == []
        assert events.drops == ["point_time_units"] * 4, (field, events.drops)


def test_a_scan_waiting_for_the_odometry_of_its_last_point_is_integrated_once_it_came_not_tried_before() -> None:
    events = Events()
    stage = IntegrationStage(WIDE, OdometryConfig(), IntegrationWaitConfig(point_time_field="time"),
                             on_drop=events.drop, on_warning=events.warn)
    cloud = np.zeros(4, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("time", "f4")])
    cloud["x"] = 1.0
    cloud["time"] = [0.0, 0.03, 0.06, 0.09]  # the sweep lasts 90 ms after the scan stamp
    tries = []
    placed = stage._integrate
    stage._integrate = lambda *args: tries.append(args[1]) or placed(*args)
    stage.add_odometry(S0, planar_transform(0.0, 0.0, 0.0))
    assert stage.add_scan(S0, cloud) == [] and tries == []  # its later points have no pose yet
    for k in range(1, 5):  # odometry every 20 ms: up to 80 ms, still short of the last point
        assert stage.add_odometry(S0 + k * 20 * MS, planar_transform(0.02 * k, 0.0, 0.0)) == []
    assert tries == []
    ready = stage.add_odometry(S0 + 100 * MS, planar_transform(0.1, 0.0, 0.0))
    assert tries == [S0] and [stamp for stamp, _ in ready] == [S0] and events.drops == []
    np.testing.assert_allclose(ready[0][1]["x"], 1.0 + np.array([0.0, 0.03, 0.06, 0.09]), atol=1e-6)
