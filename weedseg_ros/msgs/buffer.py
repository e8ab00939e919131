"""``msg.data`` of any message flavour -> a flat numpy uint8 array (shared by the PointCloud2 and Image codecs).

rclpy gives ``array.array('B')``, rosbags a numpy ``uint8`` array, hand-made messages ``bytes`` or a list of
ints.  Contiguous buffers are viewed, never copied, so decoding stays zero-copy.  Encoding fills an
``array.array('B')`` with one memcpy: assigning a numpy array or ``bytes`` to an rclpy ``uint8[]`` field would
validate and copy it element by element.
"""

from __future__ import annotations

import array
from typing import Any

import numpy as np

__all__ = ["data_as_uint8", "uint8_data"]


def data_as_uint8(data: Any, error: type[Exception], what: str = "data") -> np.ndarray:
    """``data`` as a flat uint8 array, without copying when it exposes a contiguous byte buffer.

    Accepts numpy arrays of a 1-byte integer type, ``array.array`` of typecode ``'B'``/``'b'``, bytes-like
    buffers and flat lists/tuples of integers in [0, 255]; anything else raises ``error`` (a message naming
    ``what``).
    """
    if isinstance(data, np.ndarray):
        if data.dtype.kind not in "ui" or data.dtype.itemsize != 1:
            raise error(f"{what} array has dtype {data.dtype}, expected uint8")
        return np.ascontiguousarray(data.reshape(-1)).view(np.uint8)
    if isinstance(data, array.array):
        if data.typecode not in ("B", "b"):
            raise error(f"{what} array.array has typecode {data.typecode!r}, expected 'B'")
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, (bytes, bytearray, memoryview)):
        try:
            return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
        except (TypeError, ValueError) as err:
            raise error(f"{what} is not a contiguous byte buffer: {err}") from err
    if isinstance(data, (list, tuple)):
        values = np.asarray(data)
        if values.size == 0:
            return np.zeros(0, dtype=np.uint8)
        if values.ndim != 1 or values.dtype.kind not in "ui" or values.min() < 0 or values.max() > 255:
            raise error(f"{what} list must hold integers in [0, 255]")
        return values.astype(np.uint8)
    raise error(f"{what} of type {type(data).__name__} is not a byte buffer")


def uint8_data(values: np.ndarray) -> array.array:
    """The bytes of a C-contiguous array as the ``array.array('B')`` an rclpy ``uint8[]`` field takes (one memcpy)."""
    data = array.array("B")
    data.frombytes(values.reshape(-1).view(np.uint8))
    return data
