"""An image message of a bag as colour JPEG bytes: JPEG ``CompressedImage`` bytes as they are; raw ``Image``
(rgb8, bgr8, mono8) and other compressed frames (PNG, grayscale JPEG) encoded once at the map's quality."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nistbench.io.bagmap import BagError


def jpeg_of(msg, quality: int, *, topic: str, index: int, t_ns: int, bag: Path) -> tuple[bytes, int]:
    """(colour JPEG bytes of an image message, 1 if they were encoded here and 0 if kept as they are)."""
    from nistbench.recording import jpeg

    where = f"image: topic {topic} message {index} (t {t_ns} ns)"
    if hasattr(msg, "format"):  # CompressedImage
        data = msg.data.tobytes() if hasattr(msg.data, "tobytes") else bytes(msg.data)
        try:
            jpeg.check(data)
            return data, 0
        except ValueError:
            pass
        import cv2

        array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if array is None:
            raise BagError(f"{where} ({msg.format!r}) does not decode", path=bag)
        rgb = cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
    else:  # Image
        rgb = _raw_rgb(msg, where, bag)
    out = jpeg.encode(np.ascontiguousarray(rgb), quality)
    if out is None:
        raise BagError(f"{where}: OpenCV failed to encode it as JPEG", path=bag)
    return out, 1


def _raw_rgb(msg, where: str, bag: Path) -> np.ndarray:
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(msg.encoding)
    if channels is None:
        raise BagError(f"{where} has encoding {msg.encoding!r}; import reads rgb8, bgr8 and mono8", path=bag)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if h * w == 0 or step < w * channels or data.size < h * step:
        raise BagError(f"{where}: {data.size} bytes do not hold {w}x{h} {msg.encoding} at step {step}", path=bag)
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    if channels == 1:
        return np.repeat(rows.reshape(h, w, 1), 3, axis=2)
    image = rows.reshape(h, w, 3)
    return image[:, :, ::-1] if msg.encoding == "bgr8" else image


__all__ = [
    "jpeg_of",
]
