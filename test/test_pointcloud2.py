"""PointCloud2 <-> numpy: real driver layouts, byte orders, datatypes, padding, rclpy/CDR/rosbags carriers.

Every decode is checked against ``reference_decode``, an independent per-point ``struct.unpack`` decoder
(also used by the fuzz test), so the library is never checked against itself.
"""

from __future__ import annotations

import array
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import PointCloud2, PointField

from weedseg_ros.errors import PointCloudFormatError, StampError
from weedseg_ros.msgs import pointcloud2 as pc2
from weedseg_ros.msgs.time import stamp_to_ns

# ------------------------------------------------------------------------------------------------------
# Independent reference decoder (struct.unpack, one point at a time)
# ------------------------------------------------------------------------------------------------------

STRUCT_CODE = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}
STRUCT_BITS = {1: "B", 2: "B", 3: "H", 4: "H", 5: "I", 6: "I", 7: "I", 8: "Q"}
NATIVE_NUMPY = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def reference_decode(msg) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (values (N, count) float64/int64, raw bit patterns (N, count) uint64), row-major points."""
    data = bytes(msg.data)
    order = ">" if msg.is_bigendian else "<"
    out = {}
    for f in msg.fields:
        values, bits = [], []
        for row in range(msg.height if msg.width else 0):  # (2**31, 0) is a valid empty cloud
            for col in range(msg.width):
                start = row * msg.row_step + col * msg.point_step + f.offset
                fmt_values = order + STRUCT_CODE[f.datatype] * f.count
                fmt_bits = order + STRUCT_BITS[f.datatype] * f.count
                values.append(struct.unpack_from(fmt_values, data, start))
                bits.append(struct.unpack_from(fmt_bits, data, start))
        kind = np.float64 if f.datatype in (7, 8) else np.int64
        out[f.name] = (
            np.array(values, dtype=kind).reshape(-1, f.count),
            np.array(bits, dtype=np.uint64).reshape(-1, f.count),
        )
    return out


def assert_matches_reference(cloud: np.ndarray, msg) -> None:
    """Every field of the (flat) decoded cloud equals the reference bit for bit, in native order."""
    reference = reference_decode(msg)
    assert list(cloud.dtype.names) == [f.name for f in msg.fields]
    n = msg.height * msg.width
    assert cloud.shape == (n,)
    for f in msg.fields:
        column = cloud[f.name].reshape(n, f.count)
        assert column.dtype == np.dtype(NATIVE_NUMPY[f.datatype]), f.name
        assert column.dtype.isnative
        values, bits = reference[f.name]
        unsigned = np.dtype(f"u{column.dtype.itemsize}")
        np.testing.assert_array_equal(column.view(unsigned).astype(np.uint64), bits, err_msg=f.name)
        if f.datatype in (7, 8):
            with np.errstate(invalid="ignore"):  # signalling NaNs in random bytes
                widened = column.astype(np.float64)
            np.testing.assert_array_equal(widened, values, err_msg=f.name)  # NaN == NaN
        else:
            np.testing.assert_array_equal(column.astype(np.int64), values, err_msg=f.name)


# ------------------------------------------------------------------------------------------------------
# Real driver layouts (ENVIRONMENT.md): (fields, point_step, height, width)
# ------------------------------------------------------------------------------------------------------

F32, F64, U8, U16, U32 = pc2.FLOAT32, pc2.FLOAT64, pc2.UINT8, pc2.UINT16, pc2.UINT32
LAYOUTS = {
    "velodyne": (
        [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 12, F32), ("ring", 16, U16), ("time", 18, F32)],
        22,
        60,  # firings
        16,  # rings
    ),
    "ouster": (
        [
            ("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 16, F32), ("t", 20, U32),
            ("reflectivity", 24, U16), ("ring", 26, U16), ("ambient", 28, U16), ("range", 32, U32),
        ],
        48,
        32,  # beams
        1024,  # columns
    ),
    "livox": (
        [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 12, F32), ("tag", 16, U8), ("line", 17, U8),
         ("timestamp", 18, F64)],
        26,
        1,
        700,
    ),
    "hesai": (
        [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 12, F32), ("ring", 16, U16),
         ("timestamp", 18, F64)],
        26,
        1,
        700,
    ),
    "autoware_xyzircaedt": (
        [
            ("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 12, U8), ("return_type", 13, U8),
            ("channel", 14, U16), ("azimuth", 16, F32), ("elevation", 20, F32), ("distance", 24, F32),
            ("time_stamp", 28, U32),
        ],
        32,
        1,
        700,
    ),
}


def make_msg(fields, point_step, height, width, data, *, row_step=None, bigendian=False, dense=False) -> PointCloud2:
    """A real rclpy PointCloud2 with the given layout and raw data bytes."""
    msg = PointCloud2()
    msg.header.frame_id = "lidar"
    msg.height, msg.width = height, width
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=(rest[0] if rest else 1)) for n, o, d, *rest in fields]
    msg.point_step = point_step
    msg.row_step = point_step * width if row_step is None else row_step
    msg.is_bigendian = bigendian
    msg.is_dense = dense
    msg.data = array.array("B", data)
    return msg


def driver_msg(name: str, *, seed: int = 0, row_padding: int = 0) -> PointCloud2:
    """Random-byte data (random padding bytes too) in a driver layout, with NaN returns in x/y/z."""
    fields, point_step, height, width = LAYOUTS[name]
    rng = np.random.default_rng(seed)
    row_step = point_step * width + row_padding
    raw = bytearray(rng.bytes(row_step * height))
    nan_points = rng.choice(height * width, size=max(1, height * width // 10), replace=False)
    nan_bits = struct.pack("<f", float("nan"))
    for point in nan_points:  # setup only: mark ~10 % of returns as "no return"
        base = (point // width) * row_step + (point % width) * point_step
        for offset in (0, 4, 8):
            raw[base + offset: base + offset + 4] = nan_bits
    return make_msg(fields, point_step, height, width, bytes(raw), row_step=row_step)


# ------------------------------------------------------------------------------------------------------
# Driver layouts: decode, zero copy, bit-exact re-encode, serialisation, rosbags
# ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_driver_layout_decodes_like_reference_and_reencodes_bit_exactly(name):
    msg = driver_msg(name, seed=len(name))
    cloud = pc2.cloud_to_array(msg)
    assert_matches_reference(cloud, msg)
    assert cloud.dtype.itemsize == msg.point_step
    assert [cloud.dtype.fields[f.name][1] for f in msg.fields] == [f.offset for f in msg.fields]
    # Zero-copy: the decoded array is a view of msg.data.
    assert np.shares_memory(cloud, np.frombuffer(msg.data, dtype=np.uint8))

    organized = pc2.cloud_to_array(msg, keep_organized=True)
    assert organized.shape == (msg.height, msg.width)
    np.testing.assert_array_equal(organized.reshape(-1).view(np.uint8), cloud.view(np.uint8))

    back = pc2.array_to_cloud(organized, "lidar", 1_700_000_000_000_000_001)
    assert isinstance(back, PointCloud2)
    assert isinstance(back.data, array.array) and back.data.typecode == "B"
    assert (back.height, back.width, back.point_step, back.row_step) == (
        msg.height, msg.width, msg.point_step, msg.row_step)
    assert [(f.name, f.offset, f.datatype, f.count) for f in back.fields] == [
        (f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert back.is_bigendian is False
    assert back.is_dense is False  # NaN returns present
    assert bytes(back.data) == bytes(msg.data)  # bit-exact, padding bytes included
    assert stamp_to_ns(back.header.stamp) == 1_700_000_000_000_000_001
    assert back.header.frame_id == "lidar"


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_driver_layout_through_cdr_serialisation(name):
    msg = driver_msg(name, seed=3)
    encoded = pc2.array_to_cloud(pc2.cloud_to_array(msg, keep_organized=True), "lidar", 42)
    decoded_msg = deserialize_message(serialize_message(encoded), PointCloud2)
    cloud = pc2.cloud_to_array(decoded_msg)
    assert_matches_reference(cloud, msg)
    assert bytes(decoded_msg.data) == bytes(msg.data)
    assert decoded_msg.is_dense is False


TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_driver_layout_as_rosbags_message(name):
    """rclpy CDR bytes decoded by rosbags (data is a numpy uint8 array) give the same cloud."""
    msg = driver_msg(name, seed=5)
    bag_msg = TYPESTORE.deserialize_cdr(serialize_message(msg), "sensor_msgs/msg/PointCloud2")
    assert isinstance(bag_msg.data, np.ndarray)
    cloud = pc2.cloud_to_array(bag_msg)
    assert_matches_reference(cloud, msg)
    np.testing.assert_array_equal(pc2.cloud_xyz(bag_msg), pc2.cloud_xyz(msg))
    # and back into a bag-writable rosbags message via rclpy bytes
    raw = serialize_message(pc2.array_to_cloud(cloud, "lidar", 7))
    again = TYPESTORE.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")
    assert again.data.tobytes() == bytes(msg.data)


def test_rosbags_typestore_message_built_directly():
    fields, point_step, height, width = LAYOUTS["livox"]
    PointFieldBag = TYPESTORE.types["sensor_msgs/msg/PointField"]
    rng = np.random.default_rng(11)
    data = np.frombuffer(rng.bytes(point_step * width), dtype=np.uint8)
    ns = SimpleNamespace(
        height=height, width=width, point_step=point_step, row_step=point_step * width, is_bigendian=False,
        is_dense=False, data=data,
        fields=[PointFieldBag(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
    )
    cloud = pc2.cloud_to_array(ns)
    assert_matches_reference(cloud, ns)
    assert not cloud.flags.writeable or np.shares_memory(cloud, data)


def test_ouster_row_padding_flat_is_row_major_and_organized_is_a_view():
    msg = driver_msg("ouster", seed=9, row_padding=40)
    assert msg.row_step == 48 * 1024 + 40
    flat = pc2.cloud_to_array(msg)
    assert_matches_reference(flat, msg)  # reference walks rows with row_step
    organized = pc2.cloud_to_array(msg, keep_organized=True)
    assert organized.shape == (32, 1024)
    assert organized.strides == (msg.row_step, msg.point_step)
    assert np.shares_memory(organized, np.frombuffer(msg.data, dtype=np.uint8))
    np.testing.assert_array_equal(pc2.cloud_xyz(msg), pc2.cloud_xyz(flat))
    # Re-encoding drops only the row padding.
    back = pc2.array_to_cloud(organized, "os", 1)
    assert back.row_step == 48 * 1024
    rows = bytes(msg.data)
    unpadded = b"".join(rows[r * msg.row_step: r * msg.row_step + 48 * 1024] for r in range(32))
    assert bytes(back.data) == unpadded


def test_copy_option_gives_independent_writable_array():
    msg = driver_msg("velodyne", seed=1)
    before = bytes(msg.data)
    cloud = pc2.cloud_to_array(msg, copy=True)
    assert cloud.flags.writeable and not np.shares_memory(cloud, np.frombuffer(msg.data, dtype=np.uint8))
    cloud["x"] = 1.0
    assert bytes(msg.data) == before


def test_bytes_data_gives_read_only_view():
    msg = driver_msg("hesai", seed=2)
    duck = SimpleNamespace(**{k: getattr(msg, k) for k in
                              ("height", "width", "point_step", "row_step", "is_bigendian", "fields")},
                           data=bytes(msg.data))
    cloud = pc2.cloud_to_array(duck)
    assert not cloud.flags.writeable
    assert_matches_reference(cloud, duck)


def test_nan_points_kept_and_finite_mask():
    msg = driver_msg("velodyne", seed=4)
    points = pc2.cloud_xyz(msg)
    assert points.shape == (60 * 16, 3) and points.dtype == np.float32
    reference = reference_decode(msg)
    expected = np.hstack([reference[n][0] for n in "xyz"]).astype(np.float32)
    np.testing.assert_array_equal(points, expected)
    mask = pc2.cloud_finite_mask(msg)
    np.testing.assert_array_equal(mask, np.isfinite(expected).all(axis=1))
    assert (~mask).sum() >= 60 * 16 // 10
    np.testing.assert_array_equal(pc2.cloud_finite_mask(pc2.cloud_to_array(msg)), mask)
    np.testing.assert_array_equal(pc2.cloud_xyz(pc2.cloud_to_array(msg), dtype=np.float64),
                                  expected.astype(np.float64))


# ------------------------------------------------------------------------------------------------------
# Byte order, datatypes, counts
# ------------------------------------------------------------------------------------------------------

EXTREMES = {
    1: [-128, 127, 0, -1], 2: [0, 255, 1, 128], 3: [-32768, 32767, 0, -2], 4: [0, 65535, 1, 4660],
    5: [-2**31, 2**31 - 1, 0, -3], 6: [0, 2**32 - 1, 1, 305419896],
    7: [float("inf"), -0.0, 3.4028234663852886e38, 1.401298464324817e-45],
    8: [float("-inf"), 1e308, 5e-324, -2.5],
}


@pytest.mark.parametrize("bigendian", [False, True])
def test_all_datatypes_both_byte_orders(bigendian):
    order = ">" if bigendian else "<"
    fields, offset = [], 1  # leading pad byte: nothing is aligned
    for code in range(1, 9):
        fields.append((f"f{code}", offset, code))
        offset += struct.calcsize(STRUCT_CODE[code])
    point_step = offset + 3
    raw = bytearray(b"\xa5" * point_step * 4)
    for p in range(4):
        for name, off, code in fields:
            struct.pack_into(order + STRUCT_CODE[code], raw, p * point_step + off, EXTREMES[code][p])
    msg = make_msg(fields, point_step, 1, 4, bytes(raw), bigendian=bigendian)
    cloud = pc2.cloud_to_array(msg)
    assert_matches_reference(cloud, msg)
    for _, _, code in fields:
        np.testing.assert_array_equal(cloud[f"f{code}"], np.array(EXTREMES[code], dtype=NATIVE_NUMPY[code]))
        np.testing.assert_array_equal(pc2.cloud_field(msg, f"f{code}"), cloud[f"f{code}"])
    back = pc2.array_to_cloud(cloud, "f", 0)
    assert back.is_bigendian is False and back.point_step == point_step
    np.testing.assert_array_equal(pc2.cloud_to_array(back), cloud)
    if not bigendian:
        assert bytes(back.data) == bytes(raw)


def test_big_endian_xyz_keeps_signalling_nan_bits():
    point_step, n = 16, 5
    raw = bytearray(point_step * n)
    coords = np.arange(n * 3, dtype=np.float64).reshape(n, 3) * 1.5 - 4
    for p in range(n):
        struct.pack_into(">fff", raw, p * point_step, *coords[p])
        struct.pack_into(">I", raw, p * point_step + 12, 0x7F800001)  # signalling NaN in 'w'
    msg = make_msg([("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("w", 12, F32)], point_step, 1, n,
                   bytes(raw), bigendian=True)
    np.testing.assert_array_equal(pc2.cloud_xyz(msg), coords.astype(np.float32))
    np.testing.assert_array_equal(pc2.cloud_xyz(msg, dtype=np.float64), coords)
    cloud = pc2.cloud_to_array(msg)
    assert cloud.dtype["x"].isnative
    assert np.all(cloud["w"].view(np.uint32) == 0x7F800001)
    assert_matches_reference(cloud, msg)


def test_fields_with_count_become_subarrays_and_round_trip():
    fields = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("normal", 12, F32, 3), ("descriptor", 24, U8, 5),
              ("hist", 30, pc2.INT16, 2)]
    point_step, n = 36, 7
    rng = np.random.default_rng(21)
    msg = make_msg(fields, point_step, 1, n, rng.bytes(point_step * n))
    cloud = pc2.cloud_to_array(msg)
    assert cloud.dtype["normal"].shape == (3,) and cloud.dtype["descriptor"].shape == (5,)
    assert cloud["descriptor"].shape == (n, 5)
    assert_matches_reference(cloud, msg)
    np.testing.assert_array_equal(pc2.cloud_field(msg, "hist"), cloud["hist"])
    back = pc2.array_to_cloud(cloud, "m", 0)
    assert [(f.name, f.count) for f in back.fields][3:] == [("normal", 3), ("descriptor", 5), ("hist", 2)]
    assert bytes(back.data) == bytes(msg.data)


def test_non_contiguous_xyz_and_mixed_types_use_general_path():
    fields = [("z", 0, F64), ("intensity", 8, U8), ("x", 9, F32), ("y", 13, pc2.INT16)]
    point_step, height, width = 15, 3, 4
    rng = np.random.default_rng(8)
    msg = make_msg(fields, point_step, height, width, rng.bytes(height * (point_step * width + 3)),
                   row_step=point_step * width + 3)
    reference = reference_decode(msg)
    expected = np.hstack([reference[n][0] for n in "xyz"])
    np.testing.assert_array_equal(pc2.cloud_xyz(msg, dtype=np.float64), expected)


def test_empty_clouds():
    msg = make_msg(LAYOUTS["velodyne"][0], 22, 0, 0, b"")
    assert pc2.cloud_to_array(msg).shape == (0,)
    assert pc2.cloud_to_array(msg, keep_organized=True).shape == (0, 0)
    assert pc2.cloud_xyz(msg).shape == (0, 3)
    default = PointCloud2()
    assert pc2.cloud_to_array(default).size == 0
    empty = pc2.array_to_cloud(np.zeros(0, dtype=pc2.cloud_dtype(driver_msg("livox"))), "l", 0)
    assert (empty.width, empty.height, len(empty.data), empty.point_step) == (0, 1, 0, 26)
    assert pc2.cloud_to_array(empty).dtype.itemsize == 26
    # A field offset beyond the (empty) data is no reason to fail when there is no point to read.
    short = PointCloud2(height=1, width=0, point_step=22, row_step=3,
                        fields=[PointField(name="rgb", offset=18, datatype=pc2.FLOAT32, count=1)])
    short.data = array.array("B", bytes(3))
    assert pc2.cloud_field(short, "rgb").shape == (0,) and pc2.cloud_rgb(short).shape == (0, 3)


def test_cloud_fields_and_dtype_helpers():
    msg = driver_msg("ouster")
    specs = pc2.cloud_fields(msg)
    assert specs[3] == pc2.FieldSpec("intensity", 16, pc2.FLOAT32, 1)
    assert specs[-1].nbytes == 4
    dtype = pc2.cloud_dtype(msg)
    assert dtype.itemsize == 48 and dtype.fields["range"][1] == 32
    assert pc2.cloud_dtype(make_msg([("x", 0, F32)], 4, 1, 0, b"", bigendian=True), native=False)["x"].byteorder == ">"
    assert pc2.pointfield_dtype(pc2.UINT16, 2) == np.dtype(("<u2", (2,)))
    assert pc2.dtype_to_datatype(np.dtype(("<f8", (3,)))) == (pc2.FLOAT64, 3)
    assert pc2.dtype_to_datatype(np.dtype(">i2")) == (pc2.INT16, 1)
    for code, dtype in pc2.DATATYPE_TO_DTYPE.items():
        assert pc2.dtype_to_datatype(dtype) == (code, 1)
        assert getattr(PointField, pc2.DATATYPE_NAMES[code]) == code


# ------------------------------------------------------------------------------------------------------
# Encoding specifics
# ------------------------------------------------------------------------------------------------------


def test_encode_packed_array_and_is_dense():
    dt = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("rgb", "f4"), ("label", "u1")])
    cloud = np.zeros(10, dtype=dt)
    cloud["x"] = np.arange(10)
    cloud["label"] = np.arange(10) % 3
    cloud["rgb"] = pc2.pack_rgb(np.stack([np.arange(10)] * 3, axis=1).astype(np.uint8))
    msg = pc2.array_to_cloud(cloud, "base", 5)
    assert msg.is_dense is True and msg.point_step == 21 and msg.height == 1 and msg.width == 10
    assert [f.offset for f in msg.fields] == [0, 4, 8, 12, 16, 20]
    np.testing.assert_array_equal(pc2.cloud_to_array(msg), cloud)
    np.testing.assert_array_equal(pc2.cloud_rgb(msg)[:, 0], np.arange(10))
    assert pc2.array_to_cloud(cloud, "base", 5, is_dense=False).is_dense is False
    cloud["z"][3] = np.inf
    assert pc2.array_to_cloud(cloud, "base", 5).is_dense is False


def test_encode_big_endian_and_strided_input_converts_values():
    dt = np.dtype({"names": ["x", "y", "z", "ring"], "formats": [">f4", ">f4", ">f4", ">u2"],
                   "offsets": [0, 4, 8, 12], "itemsize": 16})
    cloud = np.zeros(12, dtype=dt)
    cloud["x"] = np.linspace(-1, 1, 12)
    cloud["ring"] = np.arange(12) * 1000
    strided = cloud[::3]
    msg = pc2.array_to_cloud(strided, "l", 0)
    assert msg.is_bigendian is False and msg.width == 4 and msg.point_step == 16
    decoded = pc2.cloud_to_array(msg)
    assert_matches_reference(decoded, msg)
    np.testing.assert_array_equal(decoded["x"], strided["x"])
    np.testing.assert_array_equal(decoded["ring"], strided["ring"])


@pytest.mark.parametrize(
    "dtype",
    [
        [("x", "f4"), ("flag", "?")],
        [("x", "f4"), ("h", "f2")],
        [("x", "f4"), ("big", "i8")],
        [("x", "f4"), ("u", "u8")],
        [("x", "f4"), ("name", "U4")],
        [("x", "f4"), ("raw", "S4")],
        [("x", "f4"), ("c", "c8")],
        [("x", "f4"), ("nested", [("a", "f4"), ("b", "f4")])],
        [("x", "f4"), ("obj", "O")],
        [("x", "f4"), ("ts", "M8[ns]")],
        [("x", "f4"), ("empty", "f4", (0,))],
    ],
)
def test_encode_refuses_types_without_pointfield(dtype):
    with pytest.raises(PointCloudFormatError):
        pc2.array_to_cloud(np.zeros(3, dtype=dtype), "f", 0)


def test_encode_refuses_bad_shapes_and_arguments():
    dt = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4")])
    with pytest.raises(PointCloudFormatError, match="structured"):
        pc2.array_to_cloud(np.zeros((4, 3), np.float32), "f", 0)
    with pytest.raises(PointCloudFormatError, match="1-D or 2-D"):
        pc2.array_to_cloud(np.zeros((2, 2, 2), dt), "f", 0)
    with pytest.raises(PointCloudFormatError, match="1-D or 2-D"):
        pc2.array_to_cloud(np.zeros((), dt), "f", 0)
    with pytest.raises(PointCloudFormatError, match="frame_id"):
        pc2.array_to_cloud(np.zeros(2, dt), None, 0)
    with pytest.raises(StampError):
        pc2.array_to_cloud(np.zeros(2, dt), "f", 1.5)
    with pytest.raises(StampError):
        pc2.array_to_cloud(np.zeros(2, dt), "f", 2**31 * 10**9)
    with pytest.raises(PointCloudFormatError, match="no fields"):
        pc2.array_to_cloud(np.zeros(2, np.dtype({"names": [], "formats": [], "itemsize": 4})), "f", 0)
    overlapping = np.dtype({"names": ["x", "y"], "formats": ["<f4", "<f4"], "offsets": [0, 2], "itemsize": 8})
    with pytest.raises(PointCloudFormatError, match="overlap"):
        pc2.array_to_cloud(np.zeros(2, overlapping), "f", 0)


# ------------------------------------------------------------------------------------------------------
# Malformed messages: each problem is named
# ------------------------------------------------------------------------------------------------------

XYZ_FIELDS = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32)]


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(data=bytes(11)), "data has 11 bytes"),
        (dict(row_step=20), "row_step 20 < width"),
        (dict(fields=XYZ_FIELDS + [("bad", 12, 9)]), "unknown datatype 9"),
        (dict(fields=XYZ_FIELDS + [("bad", 12, 0)]), "unknown datatype 0"),
        (dict(fields=XYZ_FIELDS + [("i", 12, F64)]), "ends past point_step"),
        (dict(fields=XYZ_FIELDS + [("i", 10, U8)]), "overlap"),
        (dict(fields=XYZ_FIELDS + [("i", 12, U8, 0)]), "count 0"),
        (dict(fields=XYZ_FIELDS + [("x", 12, F32)]), "duplicate field name"),
        (dict(fields=XYZ_FIELDS + [("", 12, F32)]), "no valid name"),
        (dict(point_step=0, row_step=0, fields=[], data=b""), "point_step is 0 with width 2"),
    ],
)
def test_malformed_message_raises_named_error(change, message):
    spec = dict(fields=XYZ_FIELDS, point_step=16, height=1, width=2, data=bytes(32), row_step=None)
    spec.update(change)
    msg = make_msg(spec["fields"], spec["point_step"], spec["height"], spec["width"], spec["data"],
                   row_step=spec["row_step"])
    with pytest.raises(PointCloudFormatError, match=message):
        pc2.cloud_to_array(msg)
    with pytest.raises(PointCloudFormatError, match=message):
        pc2.cloud_xyz(msg)


def test_missing_xyz_only_matters_where_xyz_is_asked():
    msg = make_msg([("x", 0, F32), ("intensity", 4, F32)], 8, 1, 3, bytes(24))
    assert pc2.cloud_to_array(msg).shape == (3,)
    with pytest.raises(PointCloudFormatError, match="no field.*y, z"):
        pc2.cloud_xyz(msg)
    with pytest.raises(PointCloudFormatError, match="no field"):
        pc2.cloud_xyz(pc2.cloud_to_array(msg))
    with pytest.raises(PointCloudFormatError, match="no field 'ring'"):
        pc2.cloud_field(msg, "ring")
    with pytest.raises(PointCloudFormatError, match="no 'rgb' or 'rgba'"):
        pc2.cloud_rgb(msg)
    counted = make_msg([("x", 0, F32, 3), ("y", 12, F32), ("z", 16, F32)], 20, 1, 1, bytes(20))
    with pytest.raises(PointCloudFormatError, match="count 3"):
        pc2.cloud_xyz(counted)


@pytest.mark.parametrize(
    "duck",
    [
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian=False, fields=[], data="abcd"),
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian=False, fields=[],
                        data=np.zeros(1, np.float32)),
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian=False, fields=[],
                        data=array.array("H", [0, 0])),
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian=False, fields=[],
                        data=[0, 1, 2, 300]),
        SimpleNamespace(height=-1, width=1, point_step=4, row_step=4, is_bigendian=False, fields=[], data=b""),
        SimpleNamespace(height=1.0, width=1, point_step=4, row_step=4, is_bigendian=False, fields=[], data=b""),
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian="no", fields=[], data=bytes(4)),
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian=False, fields=5, data=bytes(4)),
        SimpleNamespace(height=1, width=1, point_step=4, row_step=4, is_bigendian=False,
                        fields=[SimpleNamespace(name="x", offset=0, datatype=7)], data=bytes(4)),
        SimpleNamespace(width=1, point_step=4, row_step=4, is_bigendian=False, fields=[], data=bytes(4)),
        np.zeros(3, np.float32),
    ],
)
def test_malformed_duck_typed_messages(duck):
    with pytest.raises(PointCloudFormatError):
        pc2.cloud_to_array(duck) if not isinstance(duck, np.ndarray) else pc2.cloud_xyz(duck)


def test_data_as_list_and_memoryview_decode():
    msg = driver_msg("livox", seed=6)
    for data in (list(bytes(msg.data)), memoryview(bytes(msg.data)), bytearray(msg.data)):
        duck = SimpleNamespace(height=msg.height, width=msg.width, point_step=msg.point_step,
                               row_step=msg.row_step, is_bigendian=False, fields=msg.fields, data=data)
        assert_matches_reference(pc2.cloud_to_array(duck), msg)


# ------------------------------------------------------------------------------------------------------
# RViz colours
# ------------------------------------------------------------------------------------------------------


def test_pack_rgb_bits_and_round_trip_every_channel_value():
    values = np.arange(256, dtype=np.uint8)
    rgb = np.stack([values, values[::-1], (values * 7).astype(np.uint8)], axis=1)
    packed = pc2.pack_rgb(rgb)
    assert packed.dtype == np.float32 and packed.shape == (256,)
    bits = packed.view(np.uint32)
    expected = [(int(r) << 16) | (int(g) << 8) | int(b) for r, g, b in rgb]
    np.testing.assert_array_equal(bits, expected)
    assert pc2.pack_rgb(np.array([[255, 0, 0]], np.uint8)).view(np.uint32)[0] == 0x00FF0000
    np.testing.assert_array_equal(pc2.unpack_rgb(packed), rgb)
    np.testing.assert_array_equal(pc2.unpack_rgb(packed.astype(">f4")), rgb)
    np.testing.assert_array_equal(pc2.pack_rgb(rgb.astype(np.int64)).view(np.uint32), expected)


def test_unpack_rgba_uint32_with_alpha():
    rgba = np.array([0xFF102030, 0x80FFFFFF, 0x00000001], dtype=np.uint32)
    np.testing.assert_array_equal(pc2.unpack_rgb(rgba), [[0x10, 0x20, 0x30], [255, 255, 255], [0, 0, 1]])
    np.testing.assert_array_equal(pc2.unpack_rgb(rgba, alpha=True)[:, 3], [0xFF, 0x80, 0])


def test_rgb_and_rgba_fields_round_trip_through_cdr():
    rng = np.random.default_rng(13)
    colours = rng.integers(0, 256, size=(50, 3), dtype=np.uint8)
    colours[0] = (0, 0, 1)  # packs to the smallest float32 subnormal: must survive bit-exactly
    dt = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("rgb", "f4"), ("rgba", "u4")])
    cloud = np.zeros(50, dt)
    cloud["rgb"] = pc2.pack_rgb(colours)
    alpha = rng.integers(0, 256, size=50).astype(np.uint32)
    cloud["rgba"] = (alpha << 24) | cloud["rgb"].view(np.uint32)
    msg = deserialize_message(serialize_message(pc2.array_to_cloud(cloud, "c", 0)), PointCloud2)
    assert [(f.name, f.datatype) for f in msg.fields][3:] == [("rgb", pc2.FLOAT32), ("rgba", pc2.UINT32)]
    np.testing.assert_array_equal(pc2.cloud_rgb(msg), colours)
    np.testing.assert_array_equal(pc2.unpack_rgb(pc2.cloud_field(msg, "rgba")), colours)
    np.testing.assert_array_equal(pc2.unpack_rgb(pc2.cloud_field(msg, "rgba"), alpha=True)[:, 3], alpha)
    assert pc2.cloud_field(msg, "rgb").view(np.uint32)[0] == 1
    np.testing.assert_array_equal(pc2.cloud_rgb(cloud), colours)


@pytest.mark.parametrize(
    "bad", [np.zeros((3, 4), np.uint8), np.zeros((3, 3), np.float32), np.array([[0, 0, 256]]), np.array([[-1, 0, 0]])],
)
def test_pack_rgb_refuses_bad_input(bad):
    with pytest.raises(PointCloudFormatError):
        pc2.pack_rgb(bad)


@pytest.mark.parametrize("bad", [np.zeros(3, np.float64), np.zeros(3, np.uint16), np.zeros(3, "U4")])
def test_unpack_rgb_refuses_bad_input(bad):
    with pytest.raises(PointCloudFormatError):
        pc2.unpack_rgb(bad)


def test_cloud_field_shapes_and_native_order():
    msg = driver_msg("velodyne", seed=12)
    rings = pc2.cloud_field(msg, "ring", keep_organized=True)
    assert rings.shape == (60, 16)
    np.testing.assert_array_equal(rings.reshape(-1), reference_decode(msg)["ring"][0][:, 0])
    counted = make_msg([("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("n", 12, pc2.INT16, 3)], 18, 2, 3,
                       np.random.default_rng(3).bytes(108), bigendian=True)
    assert pc2.cloud_field(counted, "n", keep_organized=True).shape == (2, 3, 3)
    flat = pc2.cloud_field(counted, "n")
    assert flat.shape == (6, 3) and flat.dtype.isnative
    np.testing.assert_array_equal(flat, reference_decode(counted)["n"][0])
    big_array = np.zeros(4, dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4")])
    big_array["x"] = [1, 2, 3, 4]
    values = pc2.cloud_field(big_array, "x")
    assert values.dtype.isnative and values.tolist() == [1, 2, 3, 4]


def test_zero_copy_view_writes_through_to_the_message():
    msg = driver_msg("livox", seed=14)
    cloud = pc2.cloud_to_array(msg)
    cloud["tag"][0] = 77
    assert msg.data[16] == 77  # documented: a view of msg.data, not a copy


def test_pack_organized_colours_keep_shape():
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[1, 2] = (18, 52, 86)
    packed = pc2.pack_rgb(rgb)
    assert packed.shape == (2, 3) and packed.view(np.uint32)[1, 2] == 0x123456
    np.testing.assert_array_equal(pc2.unpack_rgb(packed), rgb)
