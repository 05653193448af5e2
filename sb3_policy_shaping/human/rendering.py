"""Frames as images a browser shows."""

import base64
import io

import numpy as np


def check_frame(frame: object) -> np.ndarray:
    """A rendered frame as an ``(height, width, 3)`` ``uint8`` array (RGB; an alpha channel is dropped)."""
    if frame is None:
        raise ValueError("render() returned None: make the environment with render_mode='rgb_array'")
    array = np.asarray(frame)
    if array.ndim == 2:
        array = np.repeat(array[:, :, None], 3, axis=2)
    if array.ndim != 3 or array.shape[2] not in (3, 4) or array.shape[0] < 1 or array.shape[1] < 1:
        raise ValueError(f"render() must return an RGB image (height, width, 3), got shape {array.shape}")
    if array.dtype != np.uint8:
        array = np.clip(array, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(array[:, :, :3])


def encode_jpeg(frame: np.ndarray, quality: int = 80) -> bytes:
    """
    A frame as JPEG bytes (with Pillow).

    :param frame: an RGB image (see ``check_frame``)
    :param quality: JPEG quality, 1 to 95
    """
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(check_frame(frame)).save(buffer, format="JPEG", quality=int(quality))
    return buffer.getvalue()


def jpeg_data_url(frame: np.ndarray, quality: int = 80) -> str:
    """A frame as a ``data:image/jpeg;base64,...`` address an ``<img>`` shows."""
    return "data:image/jpeg;base64," + base64.b64encode(encode_jpeg(frame, quality)).decode("ascii")
