"""MR images on the wire: sensor_msgs/Image ``32FC1`` <-> float32 arrays (rows x columns).

``header.frame_id`` is the slice's frame_id, ``header.stamp`` the acquisition time; the
pixel values are magnitudes (arbitrary units, water = 1 in the simulator's images).
"""

from __future__ import annotations

import sys

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image

ENCODING = "32FC1"


def image_msg(pixels: np.ndarray, frame_id: str, stamp: Time) -> Image:
    """A ``32FC1`` image of a 2-D array (row-major, little or big endian as this machine)."""
    array = np.ascontiguousarray(pixels, dtype=np.float32)
    if array.ndim != 2:
        raise ValueError(f"an image is a 2-D array (rows x columns), not shape {array.shape}")
    msg = Image(height=array.shape[0], width=array.shape[1], encoding=ENCODING, step=4 * array.shape[1])
    msg.is_bigendian = int(sys.byteorder == "big")
    msg.data = array.tobytes()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    return msg


def image_array(msg: Image) -> np.ndarray:
    """The pixels (float32, rows x columns) of a ``32FC1`` image; ``ValueError`` saying why not."""
    if msg.encoding != ENCODING:
        raise ValueError(f"image encoding {msg.encoding!r}, expected {ENCODING!r} (float magnitudes)")
    rows, columns, step = int(msg.height), int(msg.width), int(msg.step)
    if rows < 1 or columns < 1 or step < 4 * columns:
        raise ValueError(f"image of {rows} x {columns} pixels with a step of {step} bytes is not a 32FC1 image")
    data = bytes(msg.data)
    if len(data) < rows * step:
        raise ValueError(f"image data of {len(data)} bytes, expected {rows} rows of {step} bytes")
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    strided = np.frombuffer(data, dtype=np.uint8, count=rows * step).reshape(rows, step)
    pixels = strided[:, : 4 * columns].copy().view(dtype).reshape(rows, columns)
    return pixels.astype(np.float32)
