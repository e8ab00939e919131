"""Helpers on point clouds held as numpy structured arrays.

A cloud in the core is a 1-D (or, organized, 2-D) structured array with at least float fields ``x``,
``y``, ``z``; every other field (intensity, ring, time, gt_label, ...) is carried along untouched.  These
helpers are the one place that knows how to read/replace coordinates and add fields, so every core class
preserves unknown fields the same way.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
from numpy.lib import recfunctions as rfn

from weedseg_ros.errors import PointCloudFormatError

__all__ = [
    "XYZ",
    "require_xyz",
    "xyz",
    "finite_mask",
    "visible_mask",
    "with_xyz",
    "float_coordinates",
    "with_fields",
    "drop_fields",
    "concatenate",
    "empty_like_cloud",
    "transform_points",
]

XYZ = ("x", "y", "z")


def require_xyz(cloud: np.ndarray) -> None:
    """Raise :class:`PointCloudFormatError` unless ``cloud`` is a structured array with scalar numeric x, y, z."""
    names = cloud.dtype.names or ()
    missing = [n for n in XYZ if n not in names]
    if missing:
        raise PointCloudFormatError(f"cloud has no field(s) {', '.join(missing)} (fields: {list(names)})")
    odd = [f"{n} {cloud.dtype[n]}" for n in XYZ if cloud.dtype[n].shape != () or cloud.dtype[n].kind not in "iuf"]
    if odd:  # e.g. a PointField count > 1: one coordinate per point is what every consumer assumes
        raise PointCloudFormatError(f"coordinates must be one int or float per point, got {', '.join(odd)}")


def xyz(cloud: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """Coordinates as an ``(N, 3)`` array (a copy, flattened if the cloud is organized)."""
    require_xyz(cloud)
    flat = cloud.reshape(-1)
    out = np.empty((flat.shape[0], 3), dtype=dtype)
    for i, name in enumerate(XYZ):
        out[:, i] = flat[name]
    return out


def finite_mask(cloud: np.ndarray) -> np.ndarray:
    """Boolean mask (same shape as ``cloud``) of points whose x, y and z are all finite."""
    require_xyz(cloud)
    return np.isfinite(cloud["x"]) & np.isfinite(cloud["y"]) & np.isfinite(cloud["z"])


def visible_mask(cloud: np.ndarray) -> np.ndarray:
    """Flat boolean mask of the points that took a colour from the image: the colouriser's ``visible`` flag,
    or every point when the cloud has none (the colouriser dropped the others)."""
    flat = cloud.reshape(-1)
    if "visible" in (flat.dtype.names or ()):
        return np.asarray(flat["visible"]) != 0
    return np.ones(flat.shape[0], bool)


def with_xyz(cloud: np.ndarray, points: np.ndarray) -> np.ndarray:
    """A copy of ``cloud`` (all fields kept) with coordinates replaced by ``points`` (N, 3).

    The coordinate fields must be float (see :func:`float_coordinates`): new coordinates are never truncated.
    """
    require_xyz(cloud)
    integer = [f"{n} {cloud.dtype[n]}" for n in XYZ if cloud.dtype[n].kind != "f"]
    if integer:
        raise PointCloudFormatError(f"integer coordinates ({', '.join(integer)}) would truncate the new ones: "
                                    "convert them with float_coordinates first")
    points = np.asarray(points)
    if points.shape != (cloud.size, 3):
        raise PointCloudFormatError(f"points of shape {points.shape} do not fit a cloud of {cloud.size} points")
    out = np.array(cloud, copy=True)
    flat = out.reshape(-1)
    for i, name in enumerate(XYZ):
        flat[name] = points[:, i]
    return out


def float_coordinates(cloud: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``cloud`` with float x, y, z multiplied by ``scale`` (e.g. 0.001 for millimetres), other fields as they are.

    Integer coordinates (an INT16 / INT32 cloud) become float32, float ones keep their type; the result is
    ``cloud`` itself when the coordinates are float already and ``scale`` is 1, else a packed copy (the fields in
    their order, coordinates widened where they were narrower).
    """
    require_xyz(cloud)
    names = cloud.dtype.names
    integer = any(cloud.dtype[n].kind != "f" for n in XYZ)
    if not integer and scale == 1.0:
        return cloud
    float_type = {n: cloud.dtype[n] if cloud.dtype[n].kind == "f" else np.dtype(np.float32) for n in XYZ}
    out = np.empty(cloud.shape, dtype=[(n, float_type[n] if n in XYZ else cloud.dtype.fields[n][0]) for n in names])
    for name in names:
        if name in XYZ:
            out[name] = cloud[name].astype(float_type[name]) * float_type[name].type(scale)
        else:
            out[name] = cloud[name]
    return out


def with_fields(cloud: np.ndarray, fields: Mapping[str, np.ndarray]) -> np.ndarray:
    """A copy of ``cloud`` with ``fields`` added, or overwritten where the name exists already."""
    out = cloud
    new_names, new_values = [], []
    for name, values in fields.items():
        values = np.asarray(values)
        if values.shape[: cloud.ndim] != cloud.shape and values.size != cloud.size:
            raise PointCloudFormatError(f"field {name!r} has {values.size} values for {cloud.size} points")
        if cloud.dtype.names and name in cloud.dtype.names:
            if out is cloud:
                out = np.array(cloud, copy=True)
            out[name] = values.reshape(cloud.shape + out.dtype[name].shape)
        else:
            # (N,) or (H, W) values, or per-point sub-arrays (N, k) that become a field of shape (k,)
            per_point_shape = values.shape[cloud.ndim:] if values.shape[: cloud.ndim] == cloud.shape else ()
            new_names.append(name)
            new_values.append(values.reshape(cloud.shape + per_point_shape))
    if not new_names:
        return out if out is not cloud else np.array(cloud, copy=True)
    descr = [(n, out.dtype.fields[n][0]) for n in (out.dtype.names or ())]
    descr += [(n, v.dtype, v.shape[cloud.ndim:]) for n, v in zip(new_names, new_values)]
    result = np.empty(cloud.shape, dtype=np.dtype(descr))
    for n in out.dtype.names or ():
        result[n] = out[n]
    for n, v in zip(new_names, new_values):
        result[n] = v
    return result


def drop_fields(cloud: np.ndarray, names: tuple[str, ...] | list[str]) -> np.ndarray:
    """A packed copy of ``cloud`` without the given fields (unknown names are ignored)."""
    keep = [n for n in cloud.dtype.names or () if n not in set(names)]
    return np.array(rfn.repack_fields(cloud[keep]), copy=True)


def concatenate(clouds: list[np.ndarray]) -> np.ndarray:
    """Concatenate flat clouds; all must have the same field names and types (order may differ)."""
    if not clouds:
        raise PointCloudFormatError("nothing to concatenate")
    first = clouds[0].dtype
    packed = [c.reshape(-1) for c in clouds]
    names = first.names or ()
    for c in packed[1:]:
        if set(c.dtype.names or ()) != set(names) or any(c.dtype[n] != first[n] for n in names):
            raise PointCloudFormatError(f"cannot concatenate clouds with fields {c.dtype} and {first}")
    out = np.empty(sum(c.shape[0] for c in packed), dtype=rfn.repack_fields(np.empty(0, first)).dtype)
    start = 0
    for c in packed:
        end = start + c.shape[0]
        for n in names:
            out[n][start:end] = c[n]
        start = end
    return out


def empty_like_cloud(cloud: np.ndarray) -> np.ndarray:
    """A zero-length flat cloud with the same fields as ``cloud``."""
    return np.empty(0, dtype=cloud.dtype)


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 homogeneous transform to ``(N, 3)`` points.

    Written as nine scaled column sums rather than ``points @ R.T``: a (N, 3) x (3, 3) product goes through
    threaded BLAS, which is many times slower on a loaded two-core robot computer than this memory-bound loop.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    points = np.asarray(points)
    out = np.empty(points.shape, dtype=np.result_type(points.dtype, np.float64))
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    for axis in range(3):
        row = matrix[axis]
        np.multiply(x, row[0], out=out[:, axis])
        out[:, axis] += y * row[1]
        out[:, axis] += z * row[2]
        out[:, axis] += row[3]
    return out
