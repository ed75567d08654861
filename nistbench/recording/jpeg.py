"""The JPEG codec of the wrist camera stream: RGB arrays to the bytes a recording holds, and back.

One place, so a closed loop can hand its estimator exactly the image its recording stores (``roundtrip``), and
a replay of the recording reproduces the estimator's inputs bit for bit.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from nistbench.recording.schema import MAX_IMAGE_PIXELS, MAX_JPEG_PIXELS_PER_BYTE

# Huffman-coded frames: baseline, extended sequential, progressive (what OpenCV and cameras write). Lossless,
# hierarchical and arithmetic-coded frames are not camera images of format v1.
_SOF_HUFFMAN = {0xC0: False, 0xC1: False, 0xC2: True}
_SOF_OTHER = {0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_NO_LENGTH = {0x01, *range(0xD0, 0xD9)}  # TEM, RST0..7, SOI: markers without a length


@dataclass(frozen=True)
class Header:
    """What a JPEG's frame header (SOF) declares, read without decoding."""

    width: int
    height: int
    components: int
    progressive: bool


def header(data: bytes) -> Header:
    """The frame header of JPEG ``data``; ValueError saying why when there is none (PNG, truncated, not JPEG)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        raise ValueError("it is PNG, not JPEG")
    if data[:2] != b"\xff\xd8":
        raise ValueError("no JPEG start marker")
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ValueError(f"no marker at byte {pos} of the JPEG header")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _NO_LENGTH:
            pos += 2
            continue
        (length,) = struct.unpack_from(">H", data, pos + 2)
        if marker in _SOF_HUFFMAN or marker in _SOF_OTHER:
            if marker in _SOF_OTHER:
                raise ValueError(f"frame type {marker:#04x} is not baseline or progressive Huffman JPEG")
            if pos + 10 > len(data):
                break
            height, width, components = struct.unpack_from(">HHB", data, pos + 5)
            return Header(width, height, components, _SOF_HUFFMAN[marker])
        if marker in (0xDA, 0xD9):  # start of scan, end of image
            raise ValueError("no frame header before the image data")
        pos += 2 + length
    raise ValueError("the JPEG header ends before its frame header")


def check(data: bytes, size: tuple[int, int] | None = None) -> Header:
    """The header of a camera frame, checked before any decoding: a colour JPEG (3 components) of ``size``
    (width, height: the run's camera_info) when given, at most ``MAX_IMAGE_PIXELS``, and no more than
    ``MAX_JPEG_PIXELS_PER_BYTE`` pixels per byte of data (a header promising more is forged or truncated).
    ValueError saying what is wrong otherwise, so decoding costs bounded memory and time."""
    h = header(data)
    if h.components != 3:
        kind = "grayscale" if h.components == 1 else f"{h.components}-component"
        raise ValueError(f"it is a {kind} JPEG; the wrist camera stream is colour (3 components)")
    pixels = h.width * h.height
    if pixels == 0:
        raise ValueError(f"its header declares {h.width}x{h.height} pixels")
    if size is not None and (h.width, h.height) != tuple(size):
        raise ValueError(f"its header declares {h.width}x{h.height} pixels, the camera_info {size[0]}x{size[1]}")
    if pixels > MAX_IMAGE_PIXELS:
        raise ValueError(f"its header declares {h.width}x{h.height} pixels, more than the {MAX_IMAGE_PIXELS} of "
                         "a format v1 frame")
    if pixels > MAX_JPEG_PIXELS_PER_BYTE * len(data):
        raise ValueError(f"its header declares {h.width}x{h.height} pixels, more than {len(data)} bytes of JPEG "
                         f"can hold (at most {MAX_JPEG_PIXELS_PER_BYTE} pixels a byte): it is truncated or forged")
    return h


def encode(rgb: np.ndarray, quality: int) -> bytes | None:
    """JPEG bytes of an (H, W, 3) uint8 RGB image (OpenCV, the given quality); None if OpenCV fails."""
    import cv2

    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return jpeg.tobytes() if ok else None


def decode(data: bytes) -> np.ndarray | None:
    """The (H, W, 3) uint8 RGB image of JPEG bytes; None if they do not decode."""
    import cv2

    try:
        array = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:  # empty data
        return None
    return None if array is None else cv2.cvtColor(array, cv2.COLOR_BGR2RGB)


def roundtrip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """The image as a recording at this quality gives it back."""
    out = decode(encode(rgb, quality))
    if out is None:  # pragma: no cover - OpenCV failing on a valid array
        raise ValueError("OpenCV failed to encode or decode an image")
    return out
