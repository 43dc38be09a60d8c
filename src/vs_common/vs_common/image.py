"""sensor_msgs/Image <-> numpy, refusing messages whose size, step or encoding do not add up."""
from __future__ import annotations

import array

import numpy as np

# encoding -> (channels, dtype) as sensor_msgs/image_encodings.hpp defines them
ENCODINGS: dict[str, tuple[int, np.dtype]] = {
    "rgb8": (3, np.dtype(np.uint8)),
    "bgr8": (3, np.dtype(np.uint8)),
    "mono8": (1, np.dtype(np.uint8)),
    "mono16": (1, np.dtype(np.uint16)),
    "32FC1": (1, np.dtype(np.float32)),
}


class ImageFormatError(ValueError):
    """An Image message that cannot be a picture of its stated size and encoding."""


def image_to_numpy(msg) -> np.ndarray:
    """HxW (one channel) or HxWx3 array viewing the message's pixels (a copy only if byte order needs one)."""
    if msg.encoding not in ENCODINGS:
        raise ImageFormatError(f"unsupported encoding {msg.encoding!r}: expected one of {sorted(ENCODINGS)}")
    channels, dtype = ENCODINGS[msg.encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageFormatError(f"image has no pixels: {width}x{height}")
    row = width * channels * dtype.itemsize
    if step < row:
        raise ImageFormatError(f"step {step} is shorter than a row of {width} {msg.encoding} pixels ({row} bytes)")
    if step % dtype.itemsize:
        raise ImageFormatError(f"step {step} is not a multiple of the {dtype.itemsize}-byte {msg.encoding} sample")
    # bytes on the embedded runtime, array('B') under rclpy: both are buffers, viewed without a copy
    data = msg.data if isinstance(msg.data, (bytes, bytearray, memoryview, array.array)) else bytes(msg.data)
    if len(data) != step * height:
        raise ImageFormatError(
            f"data holds {len(data)} bytes but step {step} x height {height} needs {step * height}")
    order = ">" if msg.is_bigendian else "<"
    raw = np.frombuffer(data, dtype=dtype.newbyteorder(order)).reshape(height, step // dtype.itemsize)
    pixels = raw[:, : width * channels]
    if msg.is_bigendian and dtype.itemsize > 1:
        pixels = pixels.astype(dtype)  # to native order, so callers never see a byte-swapped view
    return pixels.reshape(height, width, channels) if channels > 1 else pixels.reshape(height, width)


def numpy_to_image(array: np.ndarray, encoding: str, header=None):
    """An Image message holding ``array`` (HxW or HxWx3) in ``encoding``, tightly packed, little-endian."""
    from vs_runtime.interfaces import Image

    if encoding not in ENCODINGS:
        raise ImageFormatError(f"unsupported encoding {encoding!r}: expected one of {sorted(ENCODINGS)}")
    channels, dtype = ENCODINGS[encoding]
    array = np.asarray(array)
    if array.dtype != dtype:
        raise ImageFormatError(f"{encoding} needs {dtype} pixels, got {array.dtype}")
    shape_ok = array.ndim == 2 if channels == 1 else (array.ndim == 3 and array.shape[2] == channels)
    if channels == 1 and array.ndim == 3 and array.shape[2] == 1:
        array, shape_ok = array[:, :, 0], True
    if not shape_ok:
        raise ImageFormatError(f"{encoding} needs {'HxW' if channels == 1 else 'HxWx3'} pixels, got shape {array.shape}")
    array = np.ascontiguousarray(array, dtype=dtype.newbyteorder("<"))
    msg = Image(height=array.shape[0], width=array.shape[1], encoding=encoding, is_bigendian=0,
                step=array.shape[1] * channels * dtype.itemsize, data=array.tobytes())
    if header is not None:
        msg.header = header
    return msg
