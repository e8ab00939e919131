"""sensor_msgs/PointCloud2 <-> numpy structured arrays.

Decoding builds a numpy dtype that mirrors the message layout exactly (field offsets, ``point_step`` as
itemsize, so unnamed padding bytes stay inside each record) and views ``msg.data`` through it.  When the
data is in native byte order the result is a **zero-copy view**: it shares memory with ``msg.data`` (and is
read-only when the data is ``bytes`` or a read-only numpy array); pass ``copy=True`` for an independent,
writable array.  Big-endian data, row padding in a flat result, and ``copy=True`` give a copy.  Writing into
a view writes into the message, and while a view exists rclpy's ``array.array`` cannot be resized.
Organized clouds come out as ``(height, width)`` (row ``r`` at ``r * row_step``, row padding honoured), or
flat in that row-major order; never transposed.

Every layout problem (sizes, offsets, datatypes, counts, duplicate or overlapping fields, ...) raises
:class:`~weedseg_ros.errors.PointCloudFormatError` naming the problem; nothing else is raised on bad input.

Works on rclpy messages (``data`` is ``array.array('B')``) and on duck-typed messages such as those of
``rosbags`` (``data`` is a numpy ``uint8`` array; fields have ``name``, ``offset``, ``datatype``, ``count``).

Encoding (:func:`array_to_cloud`) keeps every field of the structured array with its offset and the array's
itemsize as ``point_step``, so a decoded cloud re-encodes bit-exactly (padding bytes included; only fields
that need a byte swap, i.e. big-endian input, are re-packed with zeroed padding).
``msg.data`` is set from an ``array.array('B')`` filled with one ``frombytes`` memcpy: assigning a numpy
array or ``bytes`` to the rclpy field would validate and copy it element by element.
"""

from __future__ import annotations

import dataclasses
import numbers
import sys
from typing import Any, Iterable

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from weedseg_ros.core import cloud as core_cloud
from weedseg_ros.core import colour as core_colour
from weedseg_ros.errors import PointCloudFormatError
from weedseg_ros.msgs.buffer import data_as_uint8, uint8_data
from weedseg_ros.msgs.time import make_header

__all__ = [
    "INT8",
    "UINT8",
    "INT16",
    "UINT16",
    "INT32",
    "UINT32",
    "FLOAT32",
    "FLOAT64",
    "DATATYPE_NAMES",
    "DATATYPE_TO_DTYPE",
    "FieldSpec",
    "pointfield_dtype",
    "dtype_to_datatype",
    "cloud_fields",
    "cloud_dtype",
    "cloud_to_array",
    "cloud_xyz",
    "cloud_field",
    "cloud_finite_mask",
    "cloud_rgb",
    "array_to_cloud",
    "pack_rgb",
    "unpack_rgb",
]

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = 1, 2, 3, 4, 5, 6, 7, 8

DATATYPE_NAMES: dict[int, str] = {
    INT8: "INT8",
    UINT8: "UINT8",
    INT16: "INT16",
    UINT16: "UINT16",
    INT32: "INT32",
    UINT32: "UINT32",
    FLOAT32: "FLOAT32",
    FLOAT64: "FLOAT64",
}

#: PointField datatype -> little-endian numpy scalar dtype.
DATATYPE_TO_DTYPE: dict[int, np.dtype] = {
    INT8: np.dtype("<i1"),
    UINT8: np.dtype("<u1"),
    INT16: np.dtype("<i2"),
    UINT16: np.dtype("<u2"),
    INT32: np.dtype("<i4"),
    UINT32: np.dtype("<u4"),
    FLOAT32: np.dtype("<f4"),
    FLOAT64: np.dtype("<f8"),
}

_KIND_SIZE_TO_DATATYPE: dict[tuple[str, int], int] = {
    (dt.kind, dt.itemsize): code for code, dt in DATATYPE_TO_DTYPE.items()
}
_NATIVE_IS_BIG = sys.byteorder == "big"
_UINT32_MAX = 2**32 - 1


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """One validated PointField: ``count`` elements of ``datatype`` at byte ``offset`` of each point."""

    name: str
    offset: int
    datatype: int
    count: int

    @property
    def nbytes(self) -> int:
        """Bytes the field occupies in a point."""
        return DATATYPE_TO_DTYPE[self.datatype].itemsize * self.count


def pointfield_dtype(datatype: int, count: int = 1, *, bigendian: bool = False) -> np.dtype:
    """The numpy dtype of a PointField (a subarray dtype when ``count > 1``)."""
    if datatype not in DATATYPE_TO_DTYPE:
        raise PointCloudFormatError(f"unknown PointField datatype {datatype!r} (valid: 1..8)")
    if count < 1:
        raise PointCloudFormatError(f"PointField count must be >= 1, got {count}")
    base = DATATYPE_TO_DTYPE[datatype].newbyteorder(">" if bigendian else "<")
    return base if count == 1 else np.dtype((base, (count,)))


def dtype_to_datatype(dtype: np.dtype) -> tuple[int, int]:
    """``(datatype, count)`` of a numpy field dtype; refuse types with no PointField equivalent."""
    dtype = np.dtype(dtype)
    count = 1
    if dtype.subdtype is not None:
        base, shape = dtype.subdtype
        count = int(np.prod(shape))
        if count == 0:
            raise PointCloudFormatError(f"subarray field {dtype} has no elements")
        dtype = base
    if dtype.names is not None or dtype.subdtype is not None:
        raise PointCloudFormatError(f"nested field type {dtype} has no PointField equivalent")
    code = _KIND_SIZE_TO_DATATYPE.get((dtype.kind, dtype.itemsize))
    if code is None:
        raise PointCloudFormatError(f"numpy type {dtype} has no PointField equivalent")
    return code, count


# ---------------------------------------------------------------------------------------------------------
# Message layout validation
# ---------------------------------------------------------------------------------------------------------


def _as_index(value: Any, what: str) -> int:
    """A non-negative Python int from an integer attribute, else PointCloudFormatError."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise PointCloudFormatError(f"{what}={value!r} is not an integer")
    value = int(value)
    if value < 0:
        raise PointCloudFormatError(f"{what}={value} is negative")
    return value


def _attr(msg: Any, name: str) -> Any:
    try:
        return getattr(msg, name)
    except AttributeError as err:
        raise PointCloudFormatError(f"{type(msg).__name__} has no attribute {name!r}; not a PointCloud2") from err


def _validate_fields(raw_fields: Any, point_step: int) -> tuple[FieldSpec, ...]:
    """Check each field and their arrangement inside ``point_step`` bytes."""
    if isinstance(raw_fields, (str, bytes)) or not isinstance(raw_fields, Iterable):
        raise PointCloudFormatError(f"fields={raw_fields!r} is not a sequence of PointField")
    specs: list[FieldSpec] = []
    for index, field in enumerate(raw_fields):
        name = getattr(field, "name", None)
        if not isinstance(name, str) or not name:
            raise PointCloudFormatError(f"field #{index} has no valid name ({name!r})")
        offset = _as_index(getattr(field, "offset", None), f"field {name!r} offset")
        datatype = _as_index(getattr(field, "datatype", None), f"field {name!r} datatype")
        count = _as_index(getattr(field, "count", None), f"field {name!r} count")
        if datatype not in DATATYPE_TO_DTYPE:
            raise PointCloudFormatError(f"field {name!r} has unknown datatype {datatype} (valid: 1..8)")
        if count == 0:
            raise PointCloudFormatError(f"field {name!r} has count 0")
        spec = FieldSpec(name, offset, datatype, count)
        if offset + spec.nbytes > point_step:
            raise PointCloudFormatError(
                f"field {name!r} ({DATATYPE_NAMES[datatype]} x{count} at offset {offset}) "
                f"ends past point_step {point_step}"
            )
        specs.append(spec)
    names = [s.name for s in specs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise PointCloudFormatError(f"duplicate field name(s) {duplicates}")
    by_offset = sorted(specs, key=lambda s: s.offset)
    for before, after in zip(by_offset, by_offset[1:]):
        if after.offset < before.offset + before.nbytes:
            raise PointCloudFormatError(
                f"fields {before.name!r} (offset {before.offset}, {before.nbytes} B) and "
                f"{after.name!r} (offset {after.offset}) overlap"
            )
    return tuple(specs)


@dataclasses.dataclass(frozen=True)
class _Layout:
    height: int
    width: int
    point_step: int
    row_step: int
    bigendian: bool
    fields: tuple[FieldSpec, ...]
    data: np.ndarray

    def dtype(self, names: Iterable[str] | None = None, *, native: bool = False) -> np.dtype:
        """Record dtype (itemsize ``point_step``) with the given fields, in data or native byte order."""
        wanted = self.fields if names is None else [s for s in self.fields if s.name in set(names)]
        big = _NATIVE_IS_BIG if native else self.bigendian
        return np.dtype(
            {
                "names": [s.name for s in wanted],
                "formats": [pointfield_dtype(s.datatype, s.count, bigendian=big) for s in wanted],
                "offsets": [s.offset for s in wanted],
                "itemsize": self.point_step,
            }
        )

    def field(self, name: str) -> FieldSpec:
        for spec in self.fields:
            if spec.name == name:
                return spec
        raise PointCloudFormatError(f"cloud has no field {name!r} (fields: {[s.name for s in self.fields]})")

    def view(self, dtype: np.dtype, offset: int = 0) -> np.ndarray:
        """(height, width) strided view of the data (shares memory)."""
        if self.height * self.width == 0:  # no point: numpy would check the offset against the empty buffer
            return np.empty((self.height, self.width), dtype=dtype)
        return np.ndarray(
            (self.height, self.width),
            dtype=dtype,
            buffer=self.data,
            offset=offset,
            strides=(self.row_step, self.point_step),
        )


def _layout(msg: Any) -> _Layout:
    """Validate a PointCloud2 (rclpy or duck-typed) and return its layout and data bytes."""
    height = _as_index(_attr(msg, "height"), "height")
    width = _as_index(_attr(msg, "width"), "width")
    point_step = _as_index(_attr(msg, "point_step"), "point_step")
    row_step = _as_index(_attr(msg, "row_step"), "row_step")
    bigendian_raw = _attr(msg, "is_bigendian")
    if isinstance(bigendian_raw, (bool, np.bool_)) or bigendian_raw in (0, 1):
        bigendian = bool(bigendian_raw)
    else:
        raise PointCloudFormatError(f"is_bigendian={bigendian_raw!r} is not a bool")
    if point_step == 0 and width > 0:
        raise PointCloudFormatError(f"point_step is 0 with width {width}")
    if row_step < width * point_step:
        raise PointCloudFormatError(
            f"row_step {row_step} < width {width} * point_step {point_step} = {width * point_step}"
        )
    fields = _validate_fields(_attr(msg, "fields"), point_step)
    data = data_as_uint8(_attr(msg, "data"), PointCloudFormatError)
    if data.size != row_step * height:
        raise PointCloudFormatError(
            f"data has {data.size} bytes, expected row_step {row_step} * height {height} = {row_step * height}"
        )
    return _Layout(height, width, point_step, row_step, bigendian, fields, data)


def _is_message(obj: Any) -> bool:
    return not isinstance(obj, np.ndarray)


# ---------------------------------------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------------------------------------


def cloud_fields(msg: Any) -> tuple[FieldSpec, ...]:
    """The message's fields, validated against ``point_step`` (data size is not checked here)."""
    point_step = _as_index(_attr(msg, "point_step"), "point_step")
    return _validate_fields(_attr(msg, "fields"), point_step)


def cloud_dtype(msg: Any, *, native: bool = True) -> np.dtype:
    """The numpy record dtype matching the message layout (native byte order unless ``native=False``)."""
    return _layout(msg).dtype(native=native)


def _raw_copy(records: np.ndarray) -> np.ndarray:
    """Contiguous copy of whole records as opaque bytes (padding kept; ~10x faster than a field copy)."""
    if records.dtype.itemsize == 0:
        return records.copy()
    return records.view(np.dtype((np.void, records.dtype.itemsize))).copy().view(records.dtype)


def _finish(view: np.ndarray, layout: _Layout, keep_organized: bool, copy: bool) -> np.ndarray:
    """Convert a (H, W) data view to native order and the requested shape."""
    copied = False
    if layout.bigendian != _NATIVE_IS_BIG:
        native = np.zeros(view.shape, dtype=layout.dtype(native=True))  # padding bytes zeroed
        for spec in layout.fields:
            native[spec.name] = view[spec.name]  # byte swap; bit patterns (NaN payloads) kept
        view, copied = native, True
    if not keep_organized:
        if view.flags.c_contiguous:
            view = view.reshape(-1)
        else:  # padded rows: flatten by copying records
            view, copied = _raw_copy(view).reshape(-1), True
    if copy and not copied:
        view = _raw_copy(view)
    return view


def cloud_to_array(msg: Any, *, keep_organized: bool = False, copy: bool = False) -> np.ndarray:
    """Structured array of every field; flat ``(H*W,)`` row-major, or ``(H, W)`` when ``keep_organized``.

    The result is a view of ``msg.data`` when the data is native-endian and (flat) rows are unpadded; it
    may then be read-only.  ``copy=True`` always returns an independent writable array.  Non-finite
    points (``is_dense`` false) are kept.
    """
    layout = _layout(msg)
    return _finish(layout.view(layout.dtype()), layout, keep_organized, copy)


def _xyz_from_layout(layout: _Layout, dtype: Any) -> np.ndarray:
    specs = []
    missing = []
    for name in core_cloud.XYZ:
        try:
            specs.append(layout.field(name))
        except PointCloudFormatError:
            missing.append(name)
    if missing:
        raise PointCloudFormatError(
            f"cloud has no field(s) {', '.join(missing)} (fields: {[s.name for s in layout.fields]})"
        )
    for spec in specs:
        if spec.count != 1:
            raise PointCloudFormatError(f"coordinate field {spec.name!r} has count {spec.count}, expected 1")
    out = np.empty((layout.height * layout.width, 3), dtype=dtype)
    if out.shape[0] == 0:
        return out
    step = specs[0].nbytes
    same_type = all(s.datatype == specs[0].datatype for s in specs)
    contiguous = specs[1].offset == specs[0].offset + step and specs[2].offset == specs[0].offset + 2 * step
    if same_type and contiguous:
        base = DATATYPE_TO_DTYPE[specs[0].datatype].newbyteorder(">" if layout.bigendian else "<")
        if base.isnative and np.dtype(dtype) == base:
            # x, y, z as one opaque 3-word record per point: a raw strided copy, no casting.
            triples = np.ndarray(
                (layout.height, layout.width),
                dtype=np.dtype((np.void, 3 * step)),
                buffer=layout.data,
                offset=specs[0].offset,
                strides=(layout.row_step, layout.point_step),
            )
            return triples.copy().view(base).reshape(-1, 3)
        # One strided (H, W, 3) view over x, y, z and a single casting copy.
        view = np.ndarray(
            (layout.height, layout.width, 3),
            dtype=base,
            buffer=layout.data,
            offset=specs[0].offset,
            strides=(layout.row_step, layout.point_step, step),
        )
        with np.errstate(invalid="ignore", over="ignore"):  # sNaN -> NaN, out of range -> inf
            out.reshape(layout.height, layout.width, 3)[...] = view
        return out
    records = layout.view(layout.dtype(core_cloud.XYZ))
    organized = out.reshape(layout.height, layout.width, 3)
    with np.errstate(invalid="ignore", over="ignore"):
        for column, name in enumerate(core_cloud.XYZ):
            organized[..., column] = records[name]
    return out


def cloud_xyz(msg_or_array: Any, dtype: Any = np.float32) -> np.ndarray:
    """Coordinates as a new ``(N, 3)`` array (row-major over organized clouds; NaN points kept)."""
    if not _is_message(msg_or_array):
        cloud = msg_or_array
        core_cloud.require_xyz(cloud)  # also refuses subarray (count > 1) coordinates
        with np.errstate(invalid="ignore", over="ignore"):
            return core_cloud.xyz(cloud, dtype=dtype)
    return _xyz_from_layout(_layout(msg_or_array), dtype)


def cloud_field(msg_or_array: Any, name: str, *, keep_organized: bool = False) -> np.ndarray:
    """One field by name, native order: ``(N,)``, ``(N, count)`` for count > 1, ``(H, W[, count])`` organized.

    Like :func:`cloud_to_array`, this is a (strided, possibly read-only) view of the data when it can be.
    """
    if not _is_message(msg_or_array):
        cloud = msg_or_array
        if cloud.dtype.names is None or name not in cloud.dtype.names:
            raise PointCloudFormatError(f"cloud has no field {name!r} (fields: {list(cloud.dtype.names or ())})")
        values = cloud[name]
        if not values.dtype.isnative:
            values = values.astype(values.dtype.newbyteorder("="))
        return values if keep_organized else values.reshape((cloud.size,) + cloud.dtype[name].shape)
    layout = _layout(msg_or_array)
    spec = layout.field(name)
    scalar = pointfield_dtype(spec.datatype, spec.count, bigendian=layout.bigendian)
    view = layout.view(scalar, offset=spec.offset)
    if layout.bigendian != _NATIVE_IS_BIG:
        view = view.astype(view.dtype.newbyteorder("="))
    return view if keep_organized else view.reshape((-1,) + view.shape[2:])


def cloud_finite_mask(msg_or_array: Any) -> np.ndarray:
    """Flat boolean mask of points whose x, y, z are all finite."""
    if not _is_message(msg_or_array):
        return core_cloud.finite_mask(msg_or_array).reshape(-1)
    return np.isfinite(cloud_xyz(msg_or_array, dtype=np.float64)).all(axis=1)


def cloud_rgb(msg_or_array: Any) -> np.ndarray:
    """``(N, 3)`` uint8 colours from an ``rgb`` (FLOAT32 packed) or ``rgba`` (UINT32) field."""
    names = (
        [s.name for s in cloud_fields(msg_or_array)]
        if _is_message(msg_or_array)
        else list(msg_or_array.dtype.names or ())
    )
    for name in ("rgb", "rgba"):
        if name in names:
            return unpack_rgb(cloud_field(msg_or_array, name))
    raise PointCloudFormatError(f"cloud has no 'rgb' or 'rgba' field (fields: {names})")


# ---------------------------------------------------------------------------------------------------------
# Encoding
# ---------------------------------------------------------------------------------------------------------


def _array_fields(dtype: np.dtype) -> list[tuple[str, int, int, int, np.dtype]]:
    """``(name, offset, datatype, count, little-endian field dtype)`` of each field; refuse the rest."""
    if dtype.names is None:
        raise PointCloudFormatError(f"cloud must be a structured array, got dtype {dtype}")
    if not dtype.names:
        raise PointCloudFormatError("cloud has no fields")
    result = []
    ends = []
    for name in dtype.names:
        field_dtype, offset = dtype.fields[name][:2]
        code, count = dtype_to_datatype(field_dtype)
        little = pointfield_dtype(code, count, bigendian=False)
        result.append((name, int(offset), code, count, little))
        ends.append((int(offset), int(offset) + little.itemsize, name))
    ends.sort()
    for (_, end, before), (start, _, after) in zip(ends, ends[1:]):
        if start < end:
            raise PointCloudFormatError(f"fields {before!r} and {after!r} overlap")
    return result


def _is_dense(cloud: np.ndarray) -> bool:
    names = cloud.dtype.names or ()
    dense = True
    for name in core_cloud.XYZ:
        if name in names and cloud.dtype[name].kind == "f":
            dense = dense and bool(np.isfinite(cloud[name]).all())
    return dense


def array_to_cloud(
    cloud: np.ndarray,
    frame_id: str,
    stamp_ns: int,
    *,
    is_dense: bool | None = None,
) -> PointCloud2:
    """A ``sensor_msgs.msg.PointCloud2`` holding every field of ``cloud`` with its offset and itemsize.

    A 1-D array gives ``height == 1``; a 2-D array gives an organized cloud (height = rows, width = cols).
    ``is_dense`` defaults to "all x/y/z finite".  Data is little-endian (``is_bigendian`` False).
    Raises :class:`PointCloudFormatError` for arrays with no PointField equivalent, ``StampError`` for a
    stamp that does not fit ``builtin_interfaces/Time``.
    """
    if not isinstance(cloud, np.ndarray):
        raise PointCloudFormatError(f"cloud must be a numpy structured array, got {type(cloud).__name__}")
    if cloud.ndim not in (1, 2):
        raise PointCloudFormatError(f"cloud must be 1-D or 2-D (organized), got shape {cloud.shape}")
    header = make_header(frame_id, stamp_ns, PointCloudFormatError)  # a bad stamp: StampError
    fields = _array_fields(cloud.dtype)
    height, width = (1, cloud.shape[0]) if cloud.ndim == 1 else cloud.shape
    point_step = cloud.dtype.itemsize
    if point_step * width > _UINT32_MAX or height > _UINT32_MAX:
        raise PointCloudFormatError(f"cloud of shape {cloud.shape} is too large for a PointCloud2")
    target = np.dtype(
        {
            "names": [f[0] for f in fields],
            "formats": [f[4] for f in fields],
            "offsets": [f[1] for f in fields],
            "itemsize": point_step,
        }
    )
    if cloud.dtype == target:
        # Raw records as opaque bytes: a strided structured copy would copy named fields only and
        # leave padding bytes undefined, the void view keeps them (bit-exact round trips).
        packed = np.ascontiguousarray(cloud.view(np.dtype((np.void, point_step)))) if point_step else cloud
    else:
        packed = np.zeros(cloud.shape, dtype=target)  # byte-swapped fields; padding zeroed
        for name, *_ in fields:
            packed[name] = cloud[name]
    data = uint8_data(packed)

    msg = PointCloud2()
    msg.header = header
    msg.height = int(height)
    msg.width = int(width)
    msg.fields = [
        PointField(name=name, offset=offset, datatype=code, count=count) for name, offset, code, count, _ in fields
    ]
    msg.is_bigendian = False
    msg.point_step = int(point_step)
    msg.row_step = int(point_step * width)
    msg.data = data
    msg.is_dense = _is_dense(cloud) if is_dense is None else bool(is_dense)
    return msg


# ---------------------------------------------------------------------------------------------------------
# RViz colour packing
# ---------------------------------------------------------------------------------------------------------


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """RViz ``rgb`` field values: float32 whose bits are 0x00RRGGBB, from ``(N, 3)`` uint8 colours."""
    return core_colour.pack_rgb_float(rgb)


def unpack_rgb(values: np.ndarray, *, alpha: bool = False) -> np.ndarray:
    """``(N, 3)`` uint8 RGB (``(N, 4)`` RGBA with ``alpha``) from float32 ``rgb`` or uint32 ``rgba`` values.

    Both hold 0x(AA)RRGGBB in their 32 bits; the float32 bits are read without any float conversion.
    """
    rgb = core_colour.unpack_rgb(values)
    if not alpha:
        return rgb
    values = np.asarray(values)
    if values.dtype.kind == "f":
        words = core_colour.float_as_u32(values.astype(np.float32))
    else:
        words = values.astype(np.uint32)
    return np.concatenate([rgb, (words >> np.uint32(24)).astype(np.uint8)[..., None]], axis=-1)
