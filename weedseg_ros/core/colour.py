"""RViz point colours: RGB bytes <-> packed ``0x00RRGGBB`` words (UINT32, or their FLOAT32 bit view).

RViz (and PCL) read a FLOAT32 field named ``rgb`` whose 32 bits are the integer ``0x00RRGGBB``; the
float is only a container, so packing and unpacking are bit views, never numeric casts.  With a zero
top byte the pattern is a tiny (sub)normal float, never NaN, so it survives copying unchanged (but not
arithmetic: do not add or scale these floats).  A UINT32 ``rgba`` field holds ``0xAARRGGBB``.
"""

from __future__ import annotations

import numpy as np

from weedseg_ros.errors import PointCloudFormatError

__all__ = ["pack_rgb_u32", "pack_rgb_float", "unpack_rgb", "u32_as_float", "float_as_u32"]


def _rgb_bytes(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim < 1 or rgb.shape[-1] != 3:
        raise PointCloudFormatError(f"colours must have shape (..., 3), got {rgb.shape}")
    if rgb.dtype == np.uint8:
        return rgb
    if not np.issubdtype(rgb.dtype, np.integer):
        raise PointCloudFormatError(f"colours must be uint8 (or integers 0..255), got {rgb.dtype}")
    if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
        raise PointCloudFormatError("integer colours must lie in 0..255")
    return rgb.astype(np.uint8)


def pack_rgb_u32(rgb: np.ndarray) -> np.ndarray:
    """``(..., 3)`` uint8 RGB -> ``(...)`` uint32 ``0x00RRGGBB``."""
    rgb = _rgb_bytes(rgb).astype(np.uint32)
    return (rgb[..., 0] << np.uint32(16)) | (rgb[..., 1] << np.uint32(8)) | rgb[..., 2]


def u32_as_float(packed: np.ndarray) -> np.ndarray:
    """The FLOAT32 bit view of uint32 words (a copy in native byte order)."""
    return np.ascontiguousarray(packed, dtype=np.uint32).view(np.float32).copy()


def float_as_u32(values: np.ndarray) -> np.ndarray:
    """The uint32 bit view of FLOAT32 values (a copy in native byte order)."""
    return np.ascontiguousarray(values, dtype=np.float32).view(np.uint32).copy()


def pack_rgb_float(rgb: np.ndarray) -> np.ndarray:
    """``(..., 3)`` uint8 RGB -> ``(...)`` float32 whose bits are ``0x00RRGGBB`` (the RViz ``rgb`` field)."""
    return u32_as_float(pack_rgb_u32(rgb))


def unpack_rgb(values: np.ndarray) -> np.ndarray:
    """Packed colours (float32 bit view or uint32; alpha byte ignored) -> ``(..., 3)`` uint8 RGB."""
    values = np.asarray(values)
    if values.dtype == np.float32 or values.dtype == np.dtype(">f4"):
        words = float_as_u32(values.astype(np.float32))
    elif values.dtype.kind in "ui" and values.dtype.itemsize == 4:
        words = values.astype(np.uint32)
    else:
        raise PointCloudFormatError(f"packed colours must be float32 or (u)int32, got {values.dtype}")
    out = np.empty(words.shape + (3,), dtype=np.uint8)
    out[..., 0] = (words >> np.uint32(16)) & np.uint32(0xFF)
    out[..., 1] = (words >> np.uint32(8)) & np.uint32(0xFF)
    out[..., 2] = words & np.uint32(0xFF)
    return out
