"""Image <-> numpy: every encoding, step padding, big-endian, Bayer patterns, rosbags messages, errors."""

from __future__ import annotations

import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image

from weedseg_ros.errors import ImageFormatError
from weedseg_ros.msgs.image import (
    BAYER_PATTERNS,
    ENCODINGS,
    array_to_image,
    demosaic,
    image_to_array,
    image_to_rgb,
    rgb_to_bayer,
)
from weedseg_ros.msgs.time import stamp_to_ns

RNG_SEED = 7


def _random_pixels(encoding: str, rng: np.random.Generator, height: int = 6, width: int = 10) -> np.ndarray:
    info = ENCODINGS[encoding]
    shape = (height, width) if info.channels == 1 else (height, width, info.channels)
    if info.dtype.kind == "f":
        return rng.normal(size=shape).astype(np.float32)
    return rng.integers(0, np.iinfo(info.dtype).max, shape, endpoint=True).astype(info.dtype.newbyteorder("="))


def _message(encoding: str, height: int, width: int, step: int, payload: bytes, is_bigendian: int = 0) -> Image:
    msg = Image()
    msg.encoding, msg.height, msg.width, msg.step, msg.is_bigendian = encoding, height, width, step, is_bigendian
    msg.data = array.array("B", payload)
    return msg


@pytest.mark.parametrize("encoding", sorted(ENCODINGS))
def test_round_trip_every_encoding(encoding: str) -> None:
    pixels = _random_pixels(encoding, np.random.default_rng(RNG_SEED))
    msg = array_to_image(pixels, encoding, "camera", 1_700_000_000_123_456_789)
    assert msg.encoding == encoding and msg.header.frame_id == "camera"
    assert stamp_to_ns(msg.header.stamp) == 1_700_000_000_123_456_789
    assert msg.step == pixels.shape[1] * ENCODINGS[encoding].bytes_per_pixel and msg.is_bigendian == 0
    decoded = image_to_array(msg)
    assert decoded.dtype == pixels.dtype and decoded.dtype.isnative
    np.testing.assert_array_equal(decoded, pixels)
    # The wire bytes are little-endian, independent of how numpy holds the array.
    assert bytes(msg.data) == pixels.astype(ENCODINGS[encoding].dtype).tobytes()
    # rclpy serialisation round trip keeps it.
    again = deserialize_message(serialize_message(msg), Image)
    np.testing.assert_array_equal(image_to_array(again), pixels)


def test_decode_is_zero_copy_unless_asked() -> None:
    pixels = _random_pixels("rgb8", np.random.default_rng(1))
    msg = array_to_image(pixels, "rgb8", "c", 0)
    view = image_to_array(msg)
    assert np.shares_memory(view, np.frombuffer(msg.data, np.uint8))
    owned = image_to_array(msg, copy=True)
    assert not np.shares_memory(owned, np.frombuffer(msg.data, np.uint8)) and owned.flags.writeable
    read_only = type("Duck", (), dict(encoding="rgb8", height=msg.height, width=msg.width, step=msg.step,
                                      is_bigendian=0, data=bytes(msg.data)))()
    assert not image_to_array(read_only).flags.writeable
    rgb = image_to_rgb(read_only)
    assert rgb.flags.writeable and not np.shares_memory(rgb, image_to_array(read_only))


@pytest.mark.parametrize("encoding", ["rgb8", "mono16", "32FC1", "bgra8", "bayer_grbg8"])
def test_step_padding_is_skipped(encoding: str) -> None:
    rng = np.random.default_rng(2)
    pixels = _random_pixels(encoding, rng, 5, 9)
    row_bytes = 9 * ENCODINGS[encoding].bytes_per_pixel
    step = row_bytes + 7
    rows = pixels.astype(ENCODINGS[encoding].dtype).reshape(5, -1).view(np.uint8).reshape(5, row_bytes)
    padded = np.concatenate([rows, rng.integers(0, 256, (5, 7), dtype=np.uint8)], axis=1)
    msg = _message(encoding, 5, 9, step, padded.tobytes())
    np.testing.assert_array_equal(image_to_array(msg), pixels)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1", "32FC1"])
def test_big_endian_data(encoding: str) -> None:
    pixels = _random_pixels(encoding, np.random.default_rng(3))
    big_bytes = pixels.astype(ENCODINGS[encoding].dtype.newbyteorder(">")).tobytes()
    msg = _message(encoding, pixels.shape[0], pixels.shape[1], pixels.shape[1] * pixels.itemsize, big_bytes, 1)
    decoded = image_to_array(msg)
    assert decoded.dtype.isnative
    np.testing.assert_array_equal(decoded, pixels)
    written = array_to_image(pixels, encoding, "c", 0, is_bigendian=True)
    assert written.is_bigendian == 1 and bytes(written.data) == big_bytes


def test_rosbags_duck_typed_message() -> None:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (8, 12, 3), dtype=np.uint8)
    for encoding, pixels in (("rgb8", rgb), ("bayer_rggb8", rgb_to_bayer(rgb)), ("mono16", _random_pixels("mono16", rng))):
        raw = serialize_message(array_to_image(pixels, encoding, "c", 5))
        duck = typestore.deserialize_cdr(raw, "sensor_msgs/msg/Image")
        assert isinstance(duck.data, np.ndarray)
        np.testing.assert_array_equal(image_to_array(duck), pixels)
        np.testing.assert_array_equal(image_to_rgb(duck), image_to_rgb(array_to_image(pixels, encoding, "c", 5)))


def test_colour_orders_to_rgb() -> None:
    rgb = np.random.default_rng(5).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    alpha = np.full((4, 6, 1), 17, np.uint8)
    cases = {
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.concatenate([rgb, alpha], 2),
        "bgra8": np.concatenate([rgb[..., ::-1], alpha], 2),
    }
    for encoding, pixels in cases.items():
        out = image_to_rgb(array_to_image(np.ascontiguousarray(pixels), encoding, "c", 0))
        assert out.shape == (4, 6, 3) and out.dtype == np.uint8 and out.flags.c_contiguous and out.flags.writeable
        np.testing.assert_array_equal(out, rgb)


def test_mono_to_rgb() -> None:
    mono8 = np.arange(24, dtype=np.uint8).reshape(4, 6)
    np.testing.assert_array_equal(image_to_rgb(array_to_image(mono8, "mono8", "c", 0)), np.dstack([mono8] * 3))
    mono16 = np.array([[0, 65535, 32768, 257]], dtype=np.uint16)
    out = image_to_rgb(array_to_image(mono16, "mono16", "c", 0))
    np.testing.assert_array_equal(out[0, :, 0], [0, 255, 128, 1])
    for data_encoding in ("16UC1", "32FC1"):
        with pytest.raises(ImageFormatError):
            image_to_rgb(array_to_image(_random_pixels(data_encoding, np.random.default_rng(0)), data_encoding, "c", 0))


def test_sixteen_bit_colour_and_bayer_encodings_scale_to_eight_bits() -> None:
    rgb = np.random.default_rng(3).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    wide = rgb.astype(np.uint16) * 257  # 8-bit value v is 16-bit v * 257: scales back exactly
    alpha = np.full((4, 6, 1), 65535, np.uint16)
    cases = {
        "rgb16": wide,
        "bgr16": wide[..., ::-1],
        "rgba16": np.concatenate([wide, alpha], 2),
        "bgra16": np.concatenate([wide[..., ::-1], alpha], 2),
    }
    for encoding, pixels in cases.items():
        out = image_to_rgb(array_to_image(np.ascontiguousarray(pixels), encoding, "c", 0))
        np.testing.assert_array_equal(out, rgb, err_msg=encoding)
    for pattern in sorted(BAYER_PATTERNS):
        mosaic = rgb_to_bayer(rgb, pattern)
        out16 = image_to_rgb(array_to_image(mosaic.astype(np.uint16) * 257, f"bayer_{pattern}16", "c", 0))
        np.testing.assert_array_equal(out16, image_to_rgb(array_to_image(mosaic, f"bayer_{pattern}8", "c", 0)))


def _bt601_rgb(y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """RGB of video-range BT.601 Y, U, V (Y in 16..235), what UVC cameras send in YUV 4:2:2."""
    y, u, v = (np.asarray(c, np.float64) for c in (y, u, v))
    luma = 1.164 * (y - 16.0)
    rgb = np.stack([luma + 1.596 * (v - 128.0), luma - 0.813 * (v - 128.0) - 0.391 * (u - 128.0),
                    luma + 2.018 * (u - 128.0)], -1)
    return np.clip(np.rint(rgb), 0, 255)


@pytest.mark.parametrize("encoding", ["yuv422", "yuv422_yuy2"])
def test_yuv422_pixel_pairs_decode_to_their_colours(encoding: str) -> None:
    rng = np.random.default_rng(4)
    height, width = 3, 8
    luma = rng.integers(40, 200, (height, width)).astype(np.uint8)  # every pixel its own Y ...
    u = rng.integers(90, 170, (height, width // 2)).astype(np.uint8)  # ... each pixel pair one U and one V
    v = rng.integers(90, 170, (height, width // 2)).astype(np.uint8)
    packed = np.empty((height, width, 2), np.uint8)
    y_byte = 0 if encoding == "yuv422_yuy2" else 1  # YUYV: Y at even bytes; UYVY (yuv422): at odd ones
    packed[..., y_byte] = luma
    packed[:, 0::2, 1 - y_byte], packed[:, 1::2, 1 - y_byte] = u, v  # U with a pair's first pixel, V its second
    out = image_to_rgb(array_to_image(packed, encoding, "c", 0))
    assert out.shape == (height, width, 3) and out.dtype == np.uint8
    expected = _bt601_rgb(luma, np.repeat(u, 2, axis=1), np.repeat(v, 2, axis=1))
    np.testing.assert_allclose(out.astype(int), expected.astype(int), atol=2)
    odd = _message(encoding, 1, 3, 6, bytes(6))
    with pytest.raises(ImageFormatError, match="even width"):
        image_to_rgb(odd)


def _patches() -> tuple[np.ndarray, dict[str, tuple[slice, slice]]]:
    """A 32x48 RGB image of flat red, green, blue and orange 16x12 patches (interior = 4 px from edges)."""
    colours = {"red": (220, 10, 10), "green": (10, 220, 10), "blue": (10, 10, 220), "orange": (240, 150, 30)}
    image = np.zeros((32, 48, 3), np.uint8)
    interiors = {}
    for i, (name, colour) in enumerate(colours.items()):
        rows, cols = slice(0, 32), slice(12 * i, 12 * i + 12)
        image[rows, cols] = colour
        interiors[name] = (slice(4, 28), slice(12 * i + 4, 12 * i + 8))
    return image, interiors


@pytest.mark.parametrize("pattern", sorted(BAYER_PATTERNS))
def test_red_patch_comes_out_red_for_every_bayer_pattern(pattern: str) -> None:
    # Mosaic written by hand from the pattern name (independent of rgb_to_bayer): R sites 200, rest 0.
    red_row, red_col = {"rggb": (0, 0), "bggr": (1, 1), "gbrg": (1, 0), "grbg": (0, 1)}[pattern]
    raw = np.zeros((16, 16), np.uint8)
    raw[red_row::2, red_col::2] = 200
    out = image_to_rgb(array_to_image(raw, f"bayer_{pattern}8", "c", 0))
    interior = out[3:-3, 3:-3]
    assert np.all(interior[..., 0] == 200) and np.all(interior[..., 1:] == 0)
    blue_row, blue_col = 1 - red_row, 1 - red_col
    raw = np.zeros((16, 16), np.uint8)
    raw[blue_row::2, blue_col::2] = 180
    interior = image_to_rgb(array_to_image(raw, f"bayer_{pattern}8", "c", 0))[3:-3, 3:-3]
    assert np.all(interior[..., 2] == 180) and np.all(interior[..., :2] == 0)


@pytest.mark.parametrize("pattern", sorted(BAYER_PATTERNS))
@pytest.mark.parametrize("method", ["bilinear", "edge_aware", "vng"])
def test_mosaic_then_demosaic_recovers_flat_patches(pattern: str, method: str) -> None:
    image, interiors = _patches()
    raw = rgb_to_bayer(image, pattern)
    msg = array_to_image(raw, f"bayer_{pattern}8", "c", 0)
    out = image_to_rgb(msg, demosaic_method=method)
    for name, (rows, cols) in interiors.items():
        np.testing.assert_allclose(out[rows, cols].reshape(-1, 3), np.broadcast_to(image[rows, cols][0, 0], (24 * 4, 3)), atol=2, err_msg=name)


def test_rgb_to_bayer_sites() -> None:
    rgb = np.random.default_rng(6).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    raw = rgb_to_bayer(rgb, "rggb")
    assert raw[0, 0] == rgb[0, 0, 0] and raw[0, 1] == rgb[0, 1, 1] and raw[1, 0] == rgb[1, 0, 1] and raw[1, 1] == rgb[1, 1, 2]
    raw = rgb_to_bayer(rgb, "gbrg")
    assert raw[0, 0] == rgb[0, 0, 1] and raw[0, 1] == rgb[0, 1, 2] and raw[1, 0] == rgb[1, 0, 0] and raw[3, 3] == rgb[3, 3, 1]


def _valid_rgb_message() -> Image:
    return array_to_image(np.zeros((4, 5, 3), np.uint8), "rgb8", "c", 0)


@pytest.mark.parametrize(
    "change",
    [
        {"encoding": "nv12"},
        {"encoding": "RGB8"},
        {"width": 0},
        {"height": 0},
        {"step": 14},
        {"height": 5},
        {"is_bigendian": 2},
        {"data": array.array("B", bytes(59))},
    ],
)
def test_bad_messages_raise(change: dict) -> None:
    msg = _valid_rgb_message()
    for key, value in change.items():
        setattr(msg, key, value)
    with pytest.raises(ImageFormatError):
        image_to_array(msg)
    with pytest.raises(ImageFormatError):
        image_to_rgb(msg)


def test_bad_duck_typed_fields_raise() -> None:
    class Duck:
        encoding, height, width, step, is_bigendian = "mono8", 2, 2, 2, 0
        data = np.zeros(4, np.uint8)

    assert image_to_array(Duck()).shape == (2, 2)
    for name, value in (("height", 2.0), ("width", -1), ("data", np.zeros(4, np.float32)), ("data", "abcd"),
                        ("encoding", None), ("is_bigendian", 0.5), ("data", [1, 2, 300, 4])):
        duck = Duck()
        setattr(duck, name, value)
        with pytest.raises(ImageFormatError):
            image_to_array(duck)
    with pytest.raises(ImageFormatError):
        image_to_array(object())


def test_bad_arrays_raise() -> None:
    for pixels, encoding in (
        (np.zeros((4, 5), np.uint8), "rgb8"),
        (np.zeros((4, 5, 4), np.uint8), "rgb8"),
        (np.zeros((4, 5, 3), np.float32), "rgb8"),
        (np.zeros((4, 5), np.uint8), "mono16"),
        (np.zeros((4, 5), np.float64), "32FC1"),
        (np.zeros((0, 5), np.uint8), "mono8"),
        (np.zeros((4, 5), np.uint8), "jpeg"),
    ):
        with pytest.raises(ImageFormatError):
            array_to_image(pixels, encoding, "c", 0)
    with pytest.raises(ImageFormatError):
        array_to_image(np.zeros((2, 2), np.uint8), "mono8", "c", -(2**63))
    with pytest.raises(ImageFormatError):
        array_to_image(np.zeros((2, 2), np.uint8), "mono8", 5, 0)  # type: ignore[arg-type]
    with pytest.raises(ImageFormatError):
        demosaic(np.zeros((1, 8), np.uint8), "rggb")
    with pytest.raises(ImageFormatError):
        demosaic(np.zeros((4, 4), np.uint8), "rgbg")
    with pytest.raises(ImageFormatError):
        demosaic(np.zeros((4, 4), np.uint8), "rggb", method="magic")
    with pytest.raises(ImageFormatError):
        rgb_to_bayer(np.zeros((4, 4), np.uint8))


# -- sensor_msgs/CompressedImage (image_transport 'compressed') -------------------------------------------------
def _smooth_rgb(height: int = 48, width: int = 64) -> np.ndarray:
    """Red left, green right, a blue ramp downwards: distinct channels, smooth enough for JPEG."""
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[:, : width // 2, 0] = 220
    rgb[:, width // 2 :, 1] = 200
    rgb[:, :, 2] = np.linspace(0, 160, height, dtype=np.uint8)[:, None]
    return rgb


def _wire(msg):
    from sensor_msgs.msg import CompressedImage

    return deserialize_message(serialize_message(msg), CompressedImage)


def test_compressed_png_round_trips_exactly_and_jpeg_closely():
    from weedseg_ros.msgs.image import compressed_to_rgb, compressed_to_rgb_sized, rgb_to_compressed_image

    rgb = _smooth_rgb()
    png = _wire(rgb_to_compressed_image(rgb, "camera_optical", 1_700_000_000_123_456_789, image_format="png"))
    assert png.format == "rgb8; png compressed bgr8" and png.header.frame_id == "camera_optical"
    assert stamp_to_ns(png.header.stamp) == 1_700_000_000_123_456_789
    np.testing.assert_array_equal(compressed_to_rgb(png), rgb)
    decoded, width, height = compressed_to_rgb_sized(png)
    assert (width, height) == (64, 48) and decoded.flags.c_contiguous
    jpeg = _wire(rgb_to_compressed_image(rgb, "camera_optical", 1, jpeg_quality=95))
    assert jpeg.format == "rgb8; jpeg compressed bgr8" and len(jpeg.data) < rgb.nbytes
    error = np.abs(compressed_to_rgb(jpeg).astype(int) - rgb)
    assert np.median(error) <= 2 and error[:, 8:24].max() <= 12  # away from the red/green edge


def test_compressed_colour_order_follows_the_format_field():
    """A driver's plain 'jpeg' is standard (BGR in OpenCV); '... compressed rgb8' bytes were written RGB."""
    import cv2
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.msgs.image import compressed_to_rgb

    rgb = _smooth_rgb()
    ok, as_standard = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    ok2, as_rgb_bytes = cv2.imencode(".png", rgb)
    assert ok and ok2
    for fmt, data in (("png", as_standard), ("bgr8; png compressed bgr8", as_standard),
                      ("rgb8; png compressed rgb8", as_rgb_bytes)):
        msg = CompressedImage(format=fmt, data=array.array("B", data.tobytes()))
        np.testing.assert_array_equal(compressed_to_rgb(_wire(msg)), rgb, err_msg=fmt)
    ok, mono = cv2.imencode(".png", rgb[:, :, 0])
    grey = compressed_to_rgb(CompressedImage(format="mono8; png compressed mono8", data=array.array("B", mono.tobytes())))
    assert grey.shape == (48, 64, 3) and np.array_equal(grey[:, :, 0], rgb[:, :, 0]) and np.array_equal(grey[:, :, 1], grey[:, :, 2])


@pytest.mark.parametrize("case", ["truncated_jpeg", "truncated_png", "not_an_image", "empty", "depth", "corrupt_body"])
def test_bad_compressed_images_are_refused_on_arrival_or_decode(case):
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.msgs.image import check_compressed_image, compressed_to_rgb, rgb_to_compressed_image

    rgb = _smooth_rgb()
    jpeg = bytes(rgb_to_compressed_image(rgb, "c", 1).data)
    png = bytes(rgb_to_compressed_image(rgb, "c", 1, image_format="png").data)
    data, fmt, on_arrival = {
        "truncated_jpeg": (jpeg[: len(jpeg) // 2], "rgb8; jpeg compressed bgr8", True),
        "truncated_png": (png[:-30], "rgb8; png compressed bgr8", True),
        "not_an_image": (b"GIF89a" + bytes(100), "gif", True),
        "empty": (b"", "jpeg", True),
        "depth": (png, "16UC1; compressedDepth png", True),
        "corrupt_body": (png[:40] + bytes(len(png) - 52) + png[-12:], "png", False),  # signature and IEND intact
    }[case]
    msg = CompressedImage(format=fmt, data=array.array("B", data))
    if on_arrival:
        with pytest.raises(ImageFormatError):
            check_compressed_image(msg)
    else:
        check_compressed_image(msg)  # the cheap check cannot see it: decoding does
    with pytest.raises(ImageFormatError):
        compressed_to_rgb(msg)


def test_image_input_names_the_type_check_and_decoder_of_each_transport():
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.core.stages.colourisation import IMAGE_TRANSPORTS
    from weedseg_ros.msgs.image import check_colour_image, compressed_to_rgb_sized, image_input, image_to_rgb_sized

    assert image_input("raw") == (Image, check_colour_image, image_to_rgb_sized)
    assert image_input("compressed")[0] is CompressedImage and image_input("compressed")[2] is compressed_to_rgb_sized
    assert [image_input(t)[0] for t in IMAGE_TRANSPORTS] == [Image, CompressedImage]
    with pytest.raises(ImageFormatError, match="theora"):
        image_input("theora")


@pytest.mark.parametrize("pattern", sorted(BAYER_PATTERNS))
def test_compressed_bayer_mosaic_demosaics_as_the_raw_image(pattern):
    """compressed_image_transport keeps a Bayer mosaic in PNG ('bayer_rggb8; png compressed ') and, with
    jpeg_compress_bayer, in JPEG ('... compressed bayer_rggb8'): it must come out in colour, as the raw image does."""
    import cv2
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.msgs.image import compressed_to_rgb

    mosaic = rgb_to_bayer(_smooth_rgb(), pattern)
    raw = image_to_rgb(array_to_image(mosaic, f"bayer_{pattern}8", "c", 1))
    ok, png = cv2.imencode(".png", mosaic)
    msg = CompressedImage(format=f"bayer_{pattern}8; png compressed ", data=array.array("B", png.tobytes()))
    np.testing.assert_array_equal(compressed_to_rgb(msg), raw)
    assert raw[10, 5, 0] > 150 and raw[10, 50, 1] > 150  # red left, green right: colour, not grey
    ok, jpeg = cv2.imencode(".jpg", mosaic, [cv2.IMWRITE_JPEG_QUALITY, 100])
    msg = CompressedImage(format=f"bayer_{pattern}8; jpeg compressed bayer_{pattern}8", data=array.array("B", jpeg.tobytes()))
    assert np.median(np.abs(compressed_to_rgb(msg).astype(int) - raw)) <= 4


def test_colour_camera_compressed_to_mono_is_refused_not_taken_for_colour():
    """The compressed plugin's JPEG of a Bayer image is 'bayer_rggb8; jpeg compressed mono8': debayered to grey
    by the publisher.  Grey points would look like soil to the classifier: a typed error (a counted drop)."""
    import cv2
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.msgs.image import compressed_to_rgb

    ok, grey = cv2.imencode(".jpg", _smooth_rgb()[:, :, 1])
    for fmt in ("bayer_rggb8; jpeg compressed mono8", "bgr8; jpeg compressed mono8"):
        with pytest.raises(ImageFormatError, match="no colour"):
            compressed_to_rgb(CompressedImage(format=fmt, data=array.array("B", grey.tobytes())))


def test_compressed_16_bit_png_scales_as_the_raw_image():
    import cv2
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.msgs.image import compressed_to_rgb

    rgb16 = (_smooth_rgb().astype(np.uint16) * 257 + np.arange(48, dtype=np.uint16)[:, None, None]).astype(np.uint16)
    raw = image_to_rgb(array_to_image(rgb16, "rgb16", "c", 1))
    ok, png = cv2.imencode(".png", rgb16[:, :, ::-1].copy())
    msg = CompressedImage(format="rgb16; png compressed bgr16", data=array.array("B", png.tobytes()))
    np.testing.assert_array_equal(compressed_to_rgb(msg), raw)


def test_jpeg_padded_after_its_end_marker_is_accepted_and_a_cut_one_is_not():
    """Hardware JPEGs passed through by camera drivers often carry padding after the end marker."""
    from weedseg_ros.msgs.image import check_compressed_image, compressed_to_rgb, rgb_to_compressed_image

    msg = rgb_to_compressed_image(_smooth_rgb(), "c", 1)
    expected = compressed_to_rgb(msg)
    whole = bytes(msg.data)
    for padding in (bytes(1000), bytes(70_000), b"\xff" * 300 + bytes(5000)):
        msg.data = array.array("B", whole + padding)
        check_compressed_image(msg)
        np.testing.assert_array_equal(compressed_to_rgb(msg), expected)
    msg.data = array.array("B", whole[:-200] + bytes(1000))
    with pytest.raises(ImageFormatError, match="truncated JPEG"):
        check_compressed_image(msg)
