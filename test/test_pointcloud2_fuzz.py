"""Seeded fuzz of the PointCloud2 decoder: random and malformed layouts through cloud_to_array / cloud_xyz.

Each variant is judged by rules written here independently of the library: a valid message must decode
exactly like the struct.unpack reference decoder (and re-encode to the same values), an invalid one must
raise PointCloudFormatError.  Any other exception fails the test.
"""

from __future__ import annotations

import array
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from test_pointcloud2 import STRUCT_CODE, assert_matches_reference, reference_decode
from weedseg_ros.errors import PointCloudFormatError
from weedseg_ros.msgs import pointcloud2 as pc2

VARIANTS = 1500
NAMES = ("x", "y", "z", "intensity", "ring", "t", "rgb", "label")
UINT32_MAX = 2**32 - 1


def random_spec(rng: np.random.Generator) -> dict:
    """A random layout that is valid before mutation (x, y, z present most of the time)."""
    if rng.random() < 0.75:
        names = ["x", "y", "z"] + list(rng.choice(NAMES[3:], size=rng.integers(0, 4), replace=False))
    else:
        names = list(rng.choice(NAMES, size=rng.integers(0, 5), replace=False))
    # Often a packed same-type x, y, z triple (the decoder's fast path), otherwise anything goes.
    xyz_type = int(rng.choice([7, 8, 7])) if rng.random() < 0.5 else None
    fields, offset = [], 0
    for name in names:
        packed_xyz = xyz_type is not None and name in ("y", "z")
        offset += int(rng.integers(0, 3)) if rng.random() < 0.4 and not packed_xyz else 0
        in_triple = xyz_type is not None and name in ("x", "y", "z")
        datatype = xyz_type if in_triple else int(rng.integers(1, 9))
        count = int(rng.integers(2, 4)) if rng.random() < 0.15 and not in_triple else 1
        fields.append([name, offset, datatype, count])
        offset += struct.calcsize(STRUCT_CODE[datatype]) * count
    if rng.random() < 0.3:
        fields = [fields[i] for i in rng.permutation(len(fields))]
    point_step = offset + (int(rng.integers(0, 5)) if rng.random() < 0.5 else 0)
    height, width = int(rng.integers(0, 4)), int(rng.integers(0, 7))
    row_step = width * point_step + (int(rng.integers(1, 6)) if rng.random() < 0.3 else 0)
    return dict(
        height=height, width=width, point_step=point_step, row_step=row_step,
        bigendian=bool(rng.random() < 0.35), fields=fields, data=rng.bytes(row_step * height),
    )


def mutate(spec: dict, rng: np.random.Generator) -> None:
    """Apply one random corruption in place."""
    kind = int(rng.integers(0, 14))
    fields = spec["fields"]
    if kind == 0:
        cut = int(rng.integers(1, 8))
        spec["data"] = spec["data"][:-cut] if rng.random() < 0.6 else spec["data"] + bytes(cut)
    elif kind == 1:
        spec["row_step"] = max(0, spec["row_step"] + int(rng.integers(-6, 7)))
    elif kind == 2:
        spec["point_step"] = max(0, spec["point_step"] + int(rng.integers(-4, 5)))
    elif kind == 3:
        spec["point_step"] = 0
    elif kind == 4 and fields:
        fields[rng.integers(len(fields))][2] = int(rng.choice([0, 9, 10, 255, *range(1, 9)]))
    elif kind == 5 and fields:
        fields[rng.integers(len(fields))][3] = int(rng.integers(0, 4))
    elif kind == 6 and fields:
        fields[rng.integers(len(fields))][1] = int(rng.integers(0, spec["point_step"] + 5))
    elif kind == 7 and len(fields) >= 2:
        a, b = rng.choice(len(fields), size=2, replace=False)
        fields[a][0] = fields[b][0]
    elif kind == 8 and fields:
        fields[rng.integers(len(fields))][0] = ""
    elif kind == 9:
        key = "height" if rng.random() < 0.5 else "width"
        spec[key] = max(0, spec[key] + int(rng.choice([-1, 1, 2**31])))
    elif kind == 10:
        spec["bigendian"] = not spec["bigendian"]
    elif kind == 11:
        key = str(rng.choice(["height", "width", "point_step", "row_step"]))
        spec[key] = -int(rng.integers(1, 5))  # only a duck-typed message can carry this
    elif kind == 12:
        spec["row_step"] = spec["width"] * spec["point_step"] + int(rng.integers(0, 9))
        spec["data"] = rng.bytes(spec["row_step"] * spec["height"])  # valid padded rows
    elif kind == 13 and fields:
        del fields[rng.integers(len(fields))]


def reference_is_valid(spec: dict) -> bool:
    """The PointCloud2 rules, checked the slow and obvious way (pairwise overlap test)."""
    ints = [spec[k] for k in ("height", "width", "point_step", "row_step")]
    if any(v < 0 for v in ints):
        return False
    ranges = []
    for name, offset, datatype, count in spec["fields"]:
        if not name or datatype not in STRUCT_CODE or count < 1:
            return False
        end = offset + struct.calcsize(STRUCT_CODE[datatype]) * count
        if end > spec["point_step"]:
            return False
        ranges.append((offset, end))
    names = [f[0] for f in spec["fields"]]
    if len(set(names)) != len(names):
        return False
    for i, (a0, a1) in enumerate(ranges):
        for b0, b1 in ranges[i + 1:]:
            if a0 < b1 and b0 < a1:
                return False
    if spec["point_step"] == 0 and spec["width"] > 0:
        return False
    if spec["row_step"] < spec["width"] * spec["point_step"]:
        return False
    return len(spec["data"]) == spec["row_step"] * spec["height"]


def build_message(spec: dict, rng: np.random.Generator):
    """An rclpy PointCloud2 when the values fit its types, else (or at random) a duck-typed message."""
    fits_rclpy = all(0 <= spec[k] <= UINT32_MAX for k in ("height", "width", "point_step", "row_step")) and all(
        0 <= d <= 255 and 0 <= c <= UINT32_MAX for _, _, d, c in spec["fields"])
    data_kind = int(rng.integers(0, 4))
    if fits_rclpy and rng.random() < 0.5:
        msg = PointCloud2()
        msg.height, msg.width = spec["height"], spec["width"]
        msg.point_step, msg.row_step = spec["point_step"], spec["row_step"]
        msg.is_bigendian = spec["bigendian"]
        msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in spec["fields"]]
        msg.data = array.array("B", spec["data"])
        return msg
    data = [
        spec["data"],
        np.frombuffer(spec["data"], dtype=np.uint8),
        array.array("B", spec["data"]),
        bytearray(spec["data"]),
    ][data_kind]
    return SimpleNamespace(
        height=spec["height"], width=spec["width"], point_step=spec["point_step"], row_step=spec["row_step"],
        is_bigendian=spec["bigendian"], is_dense=False, data=data,
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=c) for n, o, d, c in spec["fields"]],
    )


def is_packed_triple(msg) -> bool:
    """x, y, z of one datatype at consecutive offsets (the decoder's single-copy path)."""
    by_name = {f.name: f for f in msg.fields}
    if any(n not in by_name for n in "xyz"):
        return False
    x, y, z = (by_name[n] for n in "xyz")
    size = struct.calcsize(STRUCT_CODE[x.datatype]) if x.datatype in STRUCT_CODE else 0
    return x.datatype == y.datatype == z.datatype and y.offset == x.offset + size and z.offset == x.offset + 2 * size


def expected_xyz(msg) -> np.ndarray | None:
    """Reference (N, 3) float32 coordinates, or None when xyz cannot be asked of this message."""
    counts = {f.name: f.count for f in msg.fields}
    if any(counts.get(n) != 1 for n in "xyz"):
        return None
    reference = reference_decode(msg)
    with np.errstate(invalid="ignore", over="ignore"):
        return np.hstack([reference[n][0] for n in "xyz"]).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fuzz_decoder_gives_reference_result_or_format_error(seed):
    rng = np.random.default_rng(20_260_000 + seed)
    outcomes = {"valid": 0, "invalid": 0, "xyz": 0, "packed_xyz": 0}
    for _ in range(VARIANTS // 3):
        spec = random_spec(rng)
        for _ in range(int(rng.choice([0, 0, 1, 1, 2]))):
            mutate(spec, rng)
        msg = build_message(spec, rng)
        if not reference_is_valid(spec):
            outcomes["invalid"] += 1
            with pytest.raises(PointCloudFormatError):
                pc2.cloud_to_array(msg)
            with pytest.raises(PointCloudFormatError):
                pc2.cloud_xyz(msg)
            continue
        outcomes["valid"] += 1
        cloud = pc2.cloud_to_array(msg)
        assert_matches_reference(cloud, msg)
        organized = pc2.cloud_to_array(msg, keep_organized=True)
        assert organized.shape == (spec["height"], spec["width"])
        xyz_reference = expected_xyz(msg)
        if xyz_reference is None:
            with pytest.raises(PointCloudFormatError):
                pc2.cloud_xyz(msg)
        else:
            outcomes["xyz"] += 1
            outcomes["packed_xyz"] += is_packed_triple(msg)
            np.testing.assert_array_equal(pc2.cloud_xyz(msg), xyz_reference)
        if spec["fields"]:
            back = pc2.array_to_cloud(organized, "fuzz", 0)
            assert back.is_bigendian is False
            assert_matches_reference(pc2.cloud_to_array(back), msg)
    # The generator must exercise both sides substantially, or the test proves little.
    print(outcomes)
    assert outcomes["valid"] >= VARIANTS // 3 // 4, outcomes
    assert outcomes["invalid"] >= VARIANTS // 3 // 4, outcomes
    assert outcomes["xyz"] >= VARIANTS // 3 // 8, outcomes
    assert outcomes["packed_xyz"] >= VARIANTS // 3 // 20, outcomes


def _garbage_clouds(rng: np.random.Generator, count: int) -> list[PointCloud2]:
    """``count`` rclpy PointCloud2 messages with fuzzed layouts the reference rules call invalid."""
    garbage = []
    while len(garbage) < count:
        spec = random_spec(rng)
        for _ in range(int(rng.integers(1, 3))):
            mutate(spec, rng)
        fits_rclpy = all(0 <= spec[k] <= UINT32_MAX for k in ("height", "width", "point_step", "row_step")) and all(
            0 <= d <= 255 and 0 <= c <= UINT32_MAX for _, _, d, c in spec["fields"])
        if reference_is_valid(spec) or not fits_rclpy:
            continue
        msg = PointCloud2(height=spec["height"], width=spec["width"], point_step=spec["point_step"],
                          row_step=spec["row_step"], is_bigendian=spec["bigendian"])
        msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in spec["fields"]]
        msg.data = array.array("B", spec["data"])
        garbage.append(msg)
    return garbage


def test_after_fuzzed_garbage_a_valid_cloud_is_still_decoded_and_published_by_a_node(context):
    """The pose corrector is fed fuzzed malformed clouds, and clouds that decode but cannot be a scan (no
    points, no z), all with the stamp of the valid cloud that follows: each is dropped, counted, and leaves no
    state behind -- the valid cloud is levelled and published exactly as the core computes it."""
    from test_node_harness import Harness
    from test_node_pose_corrector import BASE_HEIGHT, LIDAR_HEIGHT, ground_cloud, make_node
    from weedseg_ros.core.ground import GroundConfig, PoseCorrector
    from weedseg_ros.msgs.time import ns_to_stamp

    stamp = 1_700_000_000_000_000_000
    garbage = _garbage_clouds(np.random.default_rng(20_261_213), 12)
    for msg in garbage:
        with pytest.raises(PointCloudFormatError):
            pc2.cloud_to_array(msg)
    empty = pc2.array_to_cloud(np.zeros(0, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")]), "velodyne", stamp)
    flat = pc2.array_to_cloud(np.zeros(50, dtype=[("x", "<f4"), ("y", "<f4"), ("intensity", "<f4")]), "velodyne", stamp)
    node = make_node(context)
    harness = Harness(context, node)
    try:
        levelled = harness.collect("/weedseg/levelled", PointCloud2)
        for msg in garbage:
            msg.header.frame_id = "velodyne"
            msg.header.stamp = ns_to_stamp(stamp)
            harness.deliver(node, "/lidar/points", msg)
        harness.deliver(node, "/lidar/points", empty)
        harness.deliver(node, "/lidar/points", flat)
        drops = node.diagnostics.drops_total
        assert drops == {"malformed_cloud": len(garbage) + 1, "malformed_message": 1}, drops
        assert levelled == []
        good = ground_cloud(seed=5)
        harness.deliver(node, "/lidar/points", pc2.array_to_cloud(good, "velodyne", stamp))
        assert harness.spin_until(lambda: levelled), drops
        assert levelled[0].header.stamp == ns_to_stamp(stamp)
        config = GroundConfig(lidar_to_base=(0.0, 0.0, LIDAR_HEIGHT, 0.0, 0.0, 0.0), nominal_height=BASE_HEIGHT)
        expected, _ = PoseCorrector(config).process(good, stamp)
        out = pc2.cloud_to_array(levelled[0])
        assert out.dtype.names == expected.dtype.names
        for name in expected.dtype.names:
            np.testing.assert_allclose(out[name], expected[name], atol=1e-6, err_msg=name)
        assert drops == {"malformed_cloud": len(garbage) + 1, "malformed_message": 1}, drops
    finally:
        harness.close()
