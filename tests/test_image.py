"""sensor_msgs/Image <-> numpy: exact round trips, row padding, byte order, and refusals that name the problem."""
from __future__ import annotations

import numpy as np
import pytest

from vs_common.image import ENCODINGS, ImageFormatError, image_to_numpy, numpy_to_image
from vs_runtime.interfaces import Header, Image

RNG = np.random.default_rng(7)


def random_pixels(encoding: str, height: int = 5, width: int = 7) -> np.ndarray:
    channels, dtype = ENCODINGS[encoding]
    shape = (height, width, channels) if channels > 1 else (height, width)
    if dtype.kind == "f":
        return RNG.normal(0.0, 100.0, shape).astype(dtype)
    info = np.iinfo(dtype)
    return RNG.integers(info.min, info.max, shape, endpoint=True, dtype=dtype)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "mono16", "32FC1"])
def test_round_trip_is_exact_and_the_message_is_tightly_packed(encoding):
    pixels = random_pixels(encoding)
    msg = numpy_to_image(pixels, encoding)
    channels, dtype = ENCODINGS[encoding]
    assert (msg.height, msg.width, msg.encoding, msg.is_bigendian) == (5, 7, encoding, 0)
    assert msg.step == 7 * channels * dtype.itemsize
    assert len(msg.data) == msg.step * msg.height
    back = image_to_numpy(msg)
    assert back.dtype == dtype and back.shape == pixels.shape
    np.testing.assert_array_equal(back, pixels)


def test_data_is_row_major_little_endian_in_the_stated_channel_order():
    pixels = np.array([[[1, 2, 3], [4, 5, 6]]], dtype=np.uint8)
    assert bytes(numpy_to_image(pixels, "bgr8").data) == bytes([1, 2, 3, 4, 5, 6])  # no channel swapping
    depth = np.array([[0x0102, 0xA0B0]], dtype=np.uint16)
    assert bytes(numpy_to_image(depth, "mono16").data) == bytes([0x02, 0x01, 0xB0, 0xA0])


def test_a_640x480_rgb8_frame_round_trips():
    pixels = random_pixels("rgb8", 480, 640)
    msg = numpy_to_image(pixels, "rgb8")
    assert msg.step == 1920 and len(msg.data) == 921600
    np.testing.assert_array_equal(image_to_numpy(msg), pixels)


def test_the_header_is_carried():
    header = Header(frame_id="camera_optical_frame")
    header.stamp.sec, header.stamp.nanosec = 12, 345
    msg = numpy_to_image(random_pixels("mono8"), "mono8", header=header)
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == ("camera_optical_frame", 12, 345)


def test_a_non_contiguous_view_and_an_hxwx1_mono_array_are_accepted():
    pixels = random_pixels("rgb8", 6, 10)[:, ::2]
    np.testing.assert_array_equal(image_to_numpy(numpy_to_image(pixels, "rgb8")), pixels)
    mono = random_pixels("mono8")
    np.testing.assert_array_equal(image_to_numpy(numpy_to_image(mono[:, :, None], "mono8")), mono)


@pytest.mark.parametrize("encoding, pad", [("rgb8", 4), ("mono8", 1), ("mono16", 6), ("32FC1", 8)])
def test_row_padding_is_skipped(encoding, pad):
    pixels = random_pixels(encoding)
    row = numpy_to_image(pixels, encoding).step
    raw = np.frombuffer(numpy_to_image(pixels, encoding).data, np.uint8).reshape(5, row)
    junk = np.full((5, pad), 0xEE, np.uint8)  # padding bytes must never leak into pixels
    msg = Image(height=5, width=7, encoding=encoding, is_bigendian=0, step=row + pad,
                data=np.hstack([raw, junk]).tobytes())
    np.testing.assert_array_equal(image_to_numpy(msg), pixels)


@pytest.mark.parametrize("encoding", ["mono16", "32FC1"])
def test_big_endian_samples_are_read_into_native_order(encoding):
    pixels = random_pixels(encoding)
    channels, dtype = ENCODINGS[encoding]
    msg = Image(height=5, width=7, encoding=encoding, is_bigendian=1, step=7 * dtype.itemsize,
                data=pixels.astype(dtype.newbyteorder(">")).tobytes())
    back = image_to_numpy(msg)
    assert back.dtype == dtype and back.dtype.isnative
    np.testing.assert_array_equal(back, pixels)


def test_data_given_as_a_list_of_ints_is_read():
    msg = Image(height=1, width=2, encoding="mono8", step=2, data=b"")
    msg.data = [10, 250]
    np.testing.assert_array_equal(image_to_numpy(msg), [[10, 250]])


# -- refusals ---------------------------------------------------------------------------------------

def bad(**fields) -> Image:
    msg = numpy_to_image(random_pixels("rgb8"), "rgb8")
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


@pytest.mark.parametrize("msg, problem", [
    (bad(data=bytes(104)), "data holds 104 bytes but step 21 x height 5 needs 105"),
    (bad(data=bytes(106)), "data holds 106 bytes"),
    (bad(step=20), "step 20 is shorter than a row of 7 rgb8 pixels (21 bytes)"),
    (bad(encoding="yuv422"), "unsupported encoding 'yuv422'"),
    (bad(encoding="RGB8"), "unsupported encoding 'RGB8'"),
    (bad(height=0, data=b""), "no pixels"),
    (bad(width=0), "no pixels"),
    (Image(height=2, width=2, encoding="mono16", step=5, data=bytes(10)), "not a multiple of the 2-byte mono16"),
])
def test_inconsistent_messages_are_refused_naming_the_problem(msg, problem):
    with pytest.raises(ImageFormatError) as info:
        image_to_numpy(msg)
    assert problem in str(info.value)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("array, encoding, problem", [
    (np.zeros((4, 4, 3), np.float32), "rgb8", "rgb8 needs uint8 pixels, got float32"),
    (np.zeros((4, 4), np.uint8), "mono16", "mono16 needs uint16 pixels, got uint8"),
    (np.zeros((4, 4), np.float64), "32FC1", "32FC1 needs float32 pixels, got float64"),
    (np.zeros((4, 4), np.uint8), "rgb8", "rgb8 needs HxWx3 pixels, got shape (4, 4)"),
    (np.zeros((4, 4, 4), np.uint8), "bgr8", "bgr8 needs HxWx3 pixels, got shape (4, 4, 4)"),
    (np.zeros((4, 4, 3), np.uint8), "mono8", "mono8 needs HxW pixels, got shape (4, 4, 3)"),
    (np.zeros(16, np.uint8), "mono8", "mono8 needs HxW pixels, got shape (16,)"),
    (np.zeros((4, 4, 3), np.uint8), "rgba8", "unsupported encoding 'rgba8'"),
])
def test_arrays_that_do_not_fit_the_encoding_are_refused(array, encoding, problem):
    with pytest.raises(ImageFormatError) as info:
        numpy_to_image(array, encoding)
    assert problem in str(info.value)
