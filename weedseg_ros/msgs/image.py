"""sensor_msgs/Image <-> numpy, including Bayer demosaicing and mosaicing.

Decoding views ``msg.data`` through the row ``step`` (so padded rows cost nothing) and returns the image in
its native layout: (H, W) for one channel, (H, W, C) otherwise, with the encoding's dtype in native byte
order.  For little-endian data (``is_bigendian`` 0, what every x86/ARM driver sends) the result is a
zero-copy view of ``msg.data`` (read-only for ``bytes`` / read-only buffers); big-endian 16/32-bit data is
byte-swapped into a copy.  ``copy=True`` always gives an independent writable array.

16-bit colour and Bayer encodings are scaled to 8 bits ([0, 65535] -> [0, 255]) before conversion; YUV 4:2:2
(``yuv422`` = UYVY, ``yuv422_yuy2`` = YUYV, what usb_cam and many UVC cameras send) is converted with OpenCV.

Bayer images are demosaiced with OpenCV.  OpenCV names a Bayer pattern after the 2x2 block starting at the
*second* row and column, so ROS ``bayer_rggb8`` is OpenCV ``BayerBG`` (and bggr -> RG, gbrg -> GR,
grbg -> GB); the test suite checks with synthetic red/green/blue patches that every pattern decodes to the
right colour.

sensor_msgs/CompressedImage (what ``image_transport``'s ``compressed`` plugin publishes on ``<image>/compressed``
and what robot bags often hold instead of raw images) is decoded with OpenCV: JPEG or PNG, colour order from
the ``format`` field (``"bgr8; jpeg compressed bgr8"``: the bytes are BGR, the usual case; ``"... compressed
rgb8"``: RGB), ``compressedDepth`` refused (depth, no colour).

Every problem with a message (unknown encoding, zero size, ``step`` shorter than a row, data shorter than
``step * height``, non-integer sizes...) raises :class:`~weedseg_ros.errors.ImageFormatError`.  Works on
rclpy messages (``data`` is ``array.array('B')``) and duck-typed ones such as rosbags' (numpy uint8 ``data``).
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any, Callable

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

from weedseg_ros.errors import ImageFormatError
from weedseg_ros.msgs.buffer import data_as_uint8, uint8_data
from weedseg_ros.msgs.time import make_header

__all__ = [
    "ENCODINGS",
    "BAYER_PATTERNS",
    "EncodingInfo",
    "encoding_info",
    "image_to_array",
    "image_to_rgb",
    "check_colour_image",
    "image_to_rgb_sized",
    "array_to_image",
    "check_compressed_image",
    "compressed_to_rgb",
    "compressed_to_rgb_sized",
    "rgb_to_compressed_image",
    "image_input",
    "rgb_to_bayer",
    "demosaic",
]


@dataclasses.dataclass(frozen=True)
class EncodingInfo:
    """What the bytes of one pixel mean for an encoding."""

    dtype: np.dtype  # little-endian scalar type of one channel
    channels: int
    colour: str  # "rgb", "bgr", "rgba", "bgra", "mono", "bayer_<pattern>", "uyvy", "yuyv" or "data" (no colour)

    @property
    def bytes_per_pixel(self) -> int:
        return self.dtype.itemsize * self.channels


_U8, _U16, _F32 = np.dtype("<u1"), np.dtype("<u2"), np.dtype("<f4")

ENCODINGS: dict[str, EncodingInfo] = {
    "rgb8": EncodingInfo(_U8, 3, "rgb"),
    "bgr8": EncodingInfo(_U8, 3, "bgr"),
    "rgba8": EncodingInfo(_U8, 4, "rgba"),
    "bgra8": EncodingInfo(_U8, 4, "bgra"),
    "mono8": EncodingInfo(_U8, 1, "mono"),
    "8UC1": EncodingInfo(_U8, 1, "mono"),
    "mono16": EncodingInfo(_U16, 1, "mono"),
    "16UC1": EncodingInfo(_U16, 1, "data"),
    "32FC1": EncodingInfo(_F32, 1, "data"),
    "bayer_rggb8": EncodingInfo(_U8, 1, "bayer_rggb"),
    "bayer_bggr8": EncodingInfo(_U8, 1, "bayer_bggr"),
    "bayer_gbrg8": EncodingInfo(_U8, 1, "bayer_gbrg"),
    "bayer_grbg8": EncodingInfo(_U8, 1, "bayer_grbg"),
    "rgb16": EncodingInfo(_U16, 3, "rgb"),
    "bgr16": EncodingInfo(_U16, 3, "bgr"),
    "rgba16": EncodingInfo(_U16, 4, "rgba"),
    "bgra16": EncodingInfo(_U16, 4, "bgra"),
    "bayer_rggb16": EncodingInfo(_U16, 1, "bayer_rggb"),
    "bayer_bggr16": EncodingInfo(_U16, 1, "bayer_bggr"),
    "bayer_gbrg16": EncodingInfo(_U16, 1, "bayer_gbrg"),
    "bayer_grbg16": EncodingInfo(_U16, 1, "bayer_grbg"),
    "yuv422": EncodingInfo(_U8, 2, "uyvy"),
    "yuv422_yuy2": EncodingInfo(_U8, 2, "yuyv"),
}
_YUV_TO_RGB = {"uyvy": cv2.COLOR_YUV2RGB_UYVY, "yuyv": cv2.COLOR_YUV2RGB_YUY2}
_TO_RGB = {"bgr": cv2.COLOR_BGR2RGB, "rgba": cv2.COLOR_RGBA2RGB, "bgra": cv2.COLOR_BGRA2RGB}

#: Bayer pattern -> (row, column) of R, G on R's row, G on B's row, B inside the 2x2 cell.
BAYER_PATTERNS: dict[str, dict[str, tuple[int, int]]] = {
    "rggb": {"r": (0, 0), "g1": (0, 1), "g2": (1, 0), "b": (1, 1)},
    "bggr": {"r": (1, 1), "g1": (1, 0), "g2": (0, 1), "b": (0, 0)},
    "gbrg": {"r": (1, 0), "g1": (1, 1), "g2": (0, 0), "b": (0, 1)},
    "grbg": {"r": (0, 1), "g1": (0, 0), "g2": (1, 1), "b": (1, 0)},
}

# ROS pattern -> OpenCV conversion code (OpenCV names the pattern one row and column further in).
_OPENCV_BAYER = {"rggb": "BayerBG", "bggr": "BayerRG", "gbrg": "BayerGR", "grbg": "BayerGB"}
_DEMOSAIC_SUFFIX = {"bilinear": "", "edge_aware": "_EA", "vng": "_VNG"}


def encoding_info(encoding: Any) -> EncodingInfo:
    """Layout of ``encoding`` or :class:`ImageFormatError` if it is not supported."""
    if not isinstance(encoding, str) or encoding not in ENCODINGS:
        raise ImageFormatError(f"unsupported image encoding {encoding!r} (supported: {sorted(ENCODINGS)})")
    return ENCODINGS[encoding]


def _size(msg: Any, name: str) -> int:
    try:
        value = getattr(msg, name)
    except AttributeError as err:
        raise ImageFormatError(f"{type(msg).__name__} has no attribute {name!r}; not an Image") from err
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < 0:
        raise ImageFormatError(f"image {name}={value!r} is not a non-negative integer")
    return int(value)


def image_to_array(msg: Any, *, copy: bool = False) -> np.ndarray:
    """Pixels of an Image: (H, W) or (H, W, C), the encoding's dtype, native byte order (see module doc)."""
    try:
        encoding = msg.encoding
    except AttributeError as err:
        raise ImageFormatError(f"{type(msg).__name__} has no encoding; not an Image") from err
    info = encoding_info(encoding)
    height, width, step = _size(msg, "height"), _size(msg, "width"), _size(msg, "step")
    if height == 0 or width == 0:
        raise ImageFormatError(f"image is empty ({width}x{height})")
    row_bytes = width * info.bytes_per_pixel
    if step < row_bytes:
        raise ImageFormatError(f"step {step} is shorter than a row of {width} {encoding} pixels ({row_bytes} bytes)")
    big = getattr(msg, "is_bigendian", 0)
    if not isinstance(big, (bool, np.bool_, numbers.Integral)) or int(big) not in (0, 1):
        raise ImageFormatError(f"is_bigendian={big!r} must be 0 or 1")
    big = int(big)
    data = data_as_uint8(getattr(msg, "data", None), ImageFormatError, "image data")
    if data.size < step * height:
        raise ImageFormatError(f"image data has {data.size} bytes, {encoding} {width}x{height} step {step} needs {step * height}")
    dtype = info.dtype.newbyteorder(">" if big else "<") if info.dtype.itemsize > 1 else info.dtype
    shape: tuple[int, ...] = (height, width) if info.channels == 1 else (height, width, info.channels)
    strides: tuple[int, ...] = (step, info.bytes_per_pixel) if info.channels == 1 else (step, info.bytes_per_pixel, dtype.itemsize)
    view = np.ndarray(shape, dtype=dtype, buffer=data, offset=0, strides=strides)
    if not view.dtype.isnative:
        return view.astype(view.dtype.newbyteorder("="))
    return np.array(view, copy=True) if copy else view


def demosaic(raw: np.ndarray, pattern: str, *, method: str = "bilinear") -> np.ndarray:
    """(H, W) uint8 Bayer mosaic -> (H, W, 3) uint8 RGB with OpenCV (``bilinear``, ``edge_aware``, ``vng``)."""
    if pattern not in _OPENCV_BAYER:
        raise ImageFormatError(f"unknown Bayer pattern {pattern!r} (known: {sorted(_OPENCV_BAYER)})")
    if method not in _DEMOSAIC_SUFFIX:
        raise ImageFormatError(f"unknown demosaic method {method!r} (known: {sorted(_DEMOSAIC_SUFFIX)})")
    raw = np.asarray(raw)
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise ImageFormatError(f"a Bayer mosaic must be a (H, W) uint8 array, got {raw.dtype} {raw.shape}")
    if raw.shape[0] < 2 or raw.shape[1] < 2:
        raise ImageFormatError(f"a Bayer mosaic needs at least 2x2 pixels, got {raw.shape[1]}x{raw.shape[0]}")
    code = getattr(cv2, f"COLOR_{_OPENCV_BAYER[pattern]}2RGB{_DEMOSAIC_SUFFIX[method]}")
    if raw.strides[1] != 1:
        raw = np.ascontiguousarray(raw)
    return cv2.cvtColor(raw, code)


def rgb_to_bayer(rgb: np.ndarray, pattern: str = "rggb") -> np.ndarray:
    """Mosaic an (H, W, 3) uint8 RGB image into a (H, W) Bayer image of ``pattern`` (what a raw sensor sees)."""
    if pattern not in BAYER_PATTERNS:
        raise ImageFormatError(f"unknown Bayer pattern {pattern!r} (known: {sorted(BAYER_PATTERNS)})")
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ImageFormatError(f"rgb must be a (H, W, 3) uint8 array, got {rgb.dtype} {rgb.shape}")
    out = np.empty(rgb.shape[:2], dtype=np.uint8)
    for site, channel in (("r", 0), ("g1", 1), ("g2", 1), ("b", 2)):
        row, col = BAYER_PATTERNS[pattern][site]
        out[row::2, col::2] = rgb[row::2, col::2, channel]
    return out


def _16_to_8(values: np.ndarray) -> np.ndarray:
    """Scale the full 16-bit range onto 8 bits with rounding (0 -> 0, 65535 -> 255)."""
    return ((values.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)


def check_colour_image(msg: Any) -> None:
    """Raise :class:`ImageFormatError` unless :func:`image_to_rgb` can render ``msg`` (cheap: no conversion).

    Lets a node refuse a bad image on arrival, before it is matched with (and would take down) a good cloud.
    """
    image_to_array(msg)
    colour = ENCODINGS[msg.encoding].colour
    if colour == "data":
        raise ImageFormatError(f"encoding {msg.encoding!r} holds data, not colour; it has no RGB rendering")
    if colour in _YUV_TO_RGB and int(msg.width) % 2:
        raise ImageFormatError(f"a {msg.encoding} image needs an even width (pixel pairs share U, V), got {msg.width}")
    if colour.startswith("bayer_") and (int(msg.width) < 2 or int(msg.height) < 2):
        raise ImageFormatError(f"a Bayer mosaic needs at least 2x2 pixels, got {msg.width}x{msg.height}")


def image_to_rgb(msg: Any, *, demosaic_method: str = "bilinear") -> np.ndarray:
    """(H, W, 3) uint8 RGB (contiguous, writable) of any colour, Bayer, YUV 4:2:2 or mono Image.

    16-bit encodings are scaled from [0, 65535] to [0, 255]; depth/float encodings (16UC1, 32FC1) have no
    colour and raise :class:`ImageFormatError`.
    """
    check_colour_image(msg)
    pixels = image_to_array(msg)
    colour = ENCODINGS[msg.encoding].colour
    if pixels.dtype == np.uint16:
        pixels = _16_to_8(pixels)
    if colour in _YUV_TO_RGB:
        return cv2.cvtColor(np.ascontiguousarray(pixels), _YUV_TO_RGB[colour])
    if colour == "rgb":
        return np.array(pixels, copy=True, order="C")  # never alias (possibly read-only) message memory
    if colour in _TO_RGB:  # OpenCV's SIMD conversion: a [..., ::-1] copy is ~40x slower (9 ms for 1280x1024)
        return cv2.cvtColor(pixels, _TO_RGB[colour])
    if colour == "mono":
        return np.repeat(pixels[:, :, None], 3, axis=2)
    return demosaic(pixels, colour[len("bayer_"):], method=demosaic_method)  # the only kind left


def image_to_rgb_sized(msg: Any) -> tuple[np.ndarray, int, int]:
    """``(rgb, width, height)`` of an Image: what the colourisation stage decodes a matched image into."""
    return image_to_rgb(msg), int(msg.width), int(msg.height)


def array_to_image(
    array_: np.ndarray, encoding: str, frame_id: str, stamp_ns: int, *, is_bigendian: bool = False
) -> Image:
    """An Image message of ``array_`` (shape and dtype must fit ``encoding``); data set with one memcpy.

    ``is_bigendian=True`` writes multi-byte pixels big-endian (for tests and odd consumers).
    """
    info = encoding_info(encoding)
    pixels = np.asarray(array_)
    if info.channels == 1 and pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[:, :, 0]
    expected_ndim = 2 if info.channels == 1 else 3
    if pixels.ndim != expected_ndim or (expected_ndim == 3 and pixels.shape[2] != info.channels):
        raise ImageFormatError(f"{encoding} needs an array of shape (H, W{'' if info.channels == 1 else f', {info.channels}'}), got {pixels.shape}")
    if pixels.dtype.kind != info.dtype.kind or pixels.dtype.itemsize != info.dtype.itemsize:
        raise ImageFormatError(f"{encoding} needs dtype {info.dtype.name}, got {pixels.dtype}")
    height, width = pixels.shape[:2]
    if height == 0 or width == 0:
        raise ImageFormatError(f"image is empty ({width}x{height})")
    header = make_header(frame_id, stamp_ns, ImageFormatError, "the image")
    wire = np.ascontiguousarray(pixels, dtype=info.dtype.newbyteorder(">" if is_bigendian else "<"))
    data = uint8_data(wire)
    msg = Image()
    msg.header = header
    msg.height, msg.width = int(height), int(width)
    msg.encoding = encoding
    msg.is_bigendian = 1 if is_bigendian and info.dtype.itemsize > 1 else 0
    msg.step = int(width * info.bytes_per_pixel)
    msg.data = data
    return msg


# -- sensor_msgs/CompressedImage ----------------------------------------------------------------------------
_JPEG_START, _JPEG_END = b"\xff\xd8\xff", b"\xff\xd9"
_PNG_START, _PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def _format(msg: Any) -> str:
    return str(getattr(msg, "format", ""))


def _content_end(data: np.ndarray, chunk: int = 4096) -> int:
    """One past the last byte that is not padding (0x00 or 0xFF), searched from the end a chunk at a time."""
    end = data.size
    while end > 0:
        tail = data[max(end - chunk, 0):end]
        content = np.flatnonzero((tail != 0x00) & (tail != 0xFF))
        if content.size:
            return end - tail.size + int(content[-1]) + 1
        end -= tail.size
    return 0


def _compressed_bytes(msg: Any) -> np.ndarray:
    data = data_as_uint8(getattr(msg, "data", None), ImageFormatError, "compressed image data")
    fmt = _format(msg)
    if "compressedDepth" in fmt:
        raise ImageFormatError(f"compressed image format {fmt!r} is a depth image, not colour")
    head = bytes(data[:8])
    # Hardware JPEGs passed through by camera drivers often carry padding (0x00 / 0xFF) after the end marker;
    # without it a whole stream ends in its end marker, a cut-off one does not.
    end = _content_end(data)
    if head.startswith(_JPEG_START):
        if bytes(data[max(end - len(_JPEG_END), 0):end]) != _JPEG_END:
            raise ImageFormatError(f"compressed image ({data.size} bytes, {fmt!r}) is a truncated JPEG (no end marker)")
    elif head.startswith(_PNG_START):
        if bytes(data[max(end - len(_PNG_END), 0):end]) != _PNG_END:
            raise ImageFormatError(f"compressed image ({data.size} bytes, {fmt!r}) is a truncated PNG (no IEND chunk)")
    else:
        raise ImageFormatError(f"compressed image ({data.size} bytes, format {fmt!r}) is neither JPEG nor PNG")
    return data


def check_compressed_image(msg: Any) -> None:
    """Raise :class:`ImageFormatError` unless ``msg`` holds a whole JPEG or PNG (cheap: signature and end
    marker, no decoding), so a node refuses a cut-off image on arrival, as :func:`check_colour_image` does."""
    _compressed_bytes(msg)


def _compressed_encodings(fmt: str) -> tuple[str, str]:
    """``(source encoding, payload encoding)`` of an image_transport ``format`` (``"bayer_rggb8; png compressed "``
    -> ``("bayer_rggb8", "")``, ``"rgb8; jpeg compressed bgr8"`` -> ``("rgb8", "bgr8")``); ``""`` where not said."""
    source = fmt.split(";", 1)[0].strip() if ";" in fmt else ""
    payload = fmt.rsplit("compressed", 1)[-1].strip() if "compressed" in fmt else ""
    return source, payload


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a CompressedImage (JPEG or PNG), as :func:`image_to_rgb` renders the raw image.

    Decoded as stored (no EXIF rotation: the pixels must stay where CameraInfo says).  Three channels are BGR
    unless the payload is ``rgb*``; 16-bit PNGs are scaled to 8 bits; one channel is grey, or a Bayer mosaic
    (demosaiced) when the source encoding is ``bayer_*`` and the payload is the mosaic (PNG, or JPEG with
    ``jpeg_compress_bayer``).  A colour or Bayer camera compressed to ``mono8`` (the compressed plugin's JPEG of
    a Bayer image) has lost its colour: :class:`ImageFormatError`, not a grey image taken for colour.
    """
    data = _compressed_bytes(msg)
    fmt = _format(msg)
    source, payload = _compressed_encodings(fmt)
    try:
        decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as err:  # some OpenCV builds raise on a damaged stream instead of returning None
        raise ImageFormatError(f"compressed image ({data.size} bytes, format {fmt!r}) does not decode: {err}") from err
    if decoded is None or decoded.ndim not in (2, 3) or decoded.shape[0] == 0 or decoded.shape[1] == 0:
        raise ImageFormatError(f"compressed image ({data.size} bytes, format {fmt!r}) does not decode")
    if decoded.dtype == np.uint16:
        decoded = _16_to_8(decoded)
    elif decoded.dtype != np.uint8:
        raise ImageFormatError(f"compressed image ({fmt!r}) holds {decoded.dtype} pixels, not 8/16-bit colour")
    source_colour = ENCODINGS[source].colour if source in ENCODINGS else "mono"
    if decoded.ndim == 2 or decoded.shape[2] == 1:
        grey = np.ascontiguousarray(decoded.reshape(decoded.shape[:2]))
        if source_colour.startswith("bayer_") and payload in ("", source):
            if min(grey.shape) < 2:
                raise ImageFormatError(f"a Bayer mosaic needs at least 2x2 pixels, got {grey.shape[1]}x{grey.shape[0]}")
            return demosaic(grey, source_colour[len("bayer_"):])
        if source_colour != "mono":
            raise ImageFormatError(f"compressed image format {fmt!r}: a {source} camera compressed to one channel has no "
                                   "colour (publish it raw or as PNG, or enable jpeg_compress_bayer)")
        return np.repeat(grey[:, :, None], 3, axis=2)
    if decoded.shape[2] not in (3, 4):
        raise ImageFormatError(f"compressed image ({fmt!r}) has {decoded.shape[2]} channels")
    four = decoded.shape[2] == 4
    if payload.startswith("rgb"):  # written from RGB bytes: OpenCV read them back in the same order
        return cv2.cvtColor(decoded, cv2.COLOR_RGBA2RGB) if four else decoded
    return cv2.cvtColor(decoded, cv2.COLOR_BGRA2RGB if four else cv2.COLOR_BGR2RGB)  # SIMD, unlike a [..., ::-1] copy


def compressed_to_rgb_sized(msg: Any) -> tuple[np.ndarray, int, int]:
    """``(rgb, width, height)`` of a CompressedImage (its size is known only once decoded)."""
    rgb = compressed_to_rgb(msg)
    return rgb, int(rgb.shape[1]), int(rgb.shape[0])


def rgb_to_compressed_image(rgb: np.ndarray, frame_id: str, stamp_ns: int, *, image_format: str = "jpeg",
                            jpeg_quality: int = 95) -> CompressedImage:
    """A CompressedImage of an (H, W, 3) uint8 RGB array as image_transport's ``compressed`` plugin writes it
    (``format`` ``"rgb8; jpeg compressed bgr8"`` or ``"rgb8; png compressed bgr8"``)."""
    pixels = np.asarray(rgb)
    if pixels.ndim != 3 or pixels.shape[2] != 3 or pixels.dtype != np.uint8 or 0 in pixels.shape[:2]:
        raise ImageFormatError(f"expected a non-empty (H, W, 3) uint8 RGB array, got {pixels.dtype} {pixels.shape}")
    if image_format not in ("jpeg", "png"):
        raise ImageFormatError(f"image_format must be 'jpeg' or 'png', got {image_format!r}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if image_format == "jpeg" else []
    ok, encoded = cv2.imencode(".jpg" if image_format == "jpeg" else ".png", cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ImageFormatError(f"OpenCV could not encode a {pixels.shape[1]}x{pixels.shape[0]} image as {image_format}")
    msg = CompressedImage()
    msg.header = make_header(frame_id, stamp_ns, ImageFormatError, "the image")
    msg.format = f"rgb8; {image_format} compressed bgr8"
    msg.data = uint8_data(encoded.reshape(-1))
    return msg


def image_input(transport: str) -> tuple[type, Callable[[Any], None], Callable[[Any], tuple[np.ndarray, int, int]]]:
    """``(message type, arrival check, decoder to (rgb, width, height))`` of an image transport
    (``core.stages.colourisation.IMAGE_TRANSPORTS``): what the colouriser node and the offline graph both take images with."""
    if transport == "raw":
        return Image, check_colour_image, image_to_rgb_sized
    if transport == "compressed":
        return CompressedImage, check_compressed_image, compressed_to_rgb_sized
    raise ImageFormatError(f"unknown image transport {transport!r} (raw or compressed)")
