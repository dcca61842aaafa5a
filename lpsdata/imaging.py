"""Frame-level transforms shared by every source: decode (with JPEG shrink-on-decode), resize to
the store's size, colour order."""

from __future__ import annotations

import cv2
import numpy as np


def resize_frames(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(T, H, W, C)`` or ``(H, W, C)`` uint8 frames to ``size = (H', W')``.

    Area interpolation when shrinking (no aliasing), linear when growing. The aspect ratio is
    not preserved: sources that need a crop do it before calling this.
    """
    h, w = size
    single = frames.ndim == 3
    x = frames[None] if single else frames
    if x.shape[1:3] == (h, w):
        out = np.ascontiguousarray(x)
    else:
        interp = cv2.INTER_AREA if (x.shape[1] >= h and x.shape[2] >= w) else cv2.INTER_LINEAR
        out = np.stack([cv2.resize(f, (w, h), interpolation=interp) for f in x])
        if out.ndim == 3:  # cv2 drops a single channel
            out = out[..., None]
    return out[0] if single else out


def to_rgb(frame: np.ndarray, encoding: str) -> np.ndarray:
    """Convert a decoded frame to ``(H, W, 3)`` uint8 RGB from ``rgb8``, ``bgr8``, ``mono8``, ``rgba8``, ``bgra8``."""
    if encoding == "rgb8":
        return frame
    if encoding == "bgr8":
        return frame[..., ::-1]
    if encoding == "rgba8":
        return frame[..., :3]
    if encoding == "bgra8":
        return frame[..., 2::-1]
    if encoding == "mono8":
        f = frame if frame.ndim == 2 else frame[..., 0]
        return np.repeat(f[..., None], 3, axis=-1)
    raise ValueError(f"unsupported image encoding {encoding!r}")


JPEG_MARGIN = 1.5
"""A JPEG is decoded at 1/2, 1/4 or 1/8 scale (libjpeg scales in the DCT domain, much cheaper
than a full decode) only while that keeps at least ``JPEG_MARGIN`` x the store size; the area
resize that follows does the final low-pass (a DCT-scaled image resized by ~1x aliases).
Chosen by ``benchmarks/jpeg_shrink.py`` (``benchmarks/results/jpeg_shrink.json``): error
against a full decode + area resize, in 8-bit levels, over 256x320, 480x640 and 720x1280
JPEGs (quality 90, natural-image spectrum, edges, fine stripes) to 84, 128 and 224 px:

=========  ==========  =========  ========================  ====================
margin     mean error  p99 error  480x640 -> 84 (mean/p99)  speed vs full decode
=========  ==========  =========  ========================  ====================
1          2.95        44         3.63 / 40  (1/4 scale)    1.88x (2.36x)
1.5        1.13        26         1.14 / 13  (1/2 scale)    1.60x (1.69x)
2          0.41        22         1.14 / 13  (1/2 scale)    1.27x (1.69x)
=========  ==========  =========  ========================  ====================

JPEG q90 itself leaves 2.83 (mean over the cases) against the uncompressed image, 1.14 at
480x640 -> 84: at margin 1 the shrink adds three times JPEG's own error at the most common
setting; 1.5 brings it to JPEG's level and keeps most of the speed; 2 falls back to a full
decode more often (RT-1's 256x320 -> 84, 480x640 -> 128). Speeds: mean over the cases (in
brackets: 480x640 -> 84), one thread, best of 40 interleaved rounds on a loaded 2-core
machine."""


def jpeg_shrink(shape: tuple[int, ...], size: tuple[int, int]) -> int:
    """Largest factor in (8, 4, 2) by which a ``shape`` JPEG may be decoded and still be at
    least ``JPEG_MARGIN`` x ``size = (H, W)``; 1 when none fits."""
    for k in (8, 4, 2):
        if shape[0] // k >= JPEG_MARGIN * size[0] and shape[1] // k >= JPEG_MARGIN * size[1]:
            return k
    return 1


_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def imdecode(buf: np.ndarray, shrink: int = 1) -> np.ndarray | None:
    """Encoded image bytes (``(N,)`` uint8) -> ``(H, W, 3)`` uint8 BGR, or ``None`` when they do
    not decode. A JPEG is decoded at ``1 / shrink`` scale (see :func:`jpeg_shrink`); other
    formats at full size."""
    is_jpeg = buf[:2].tobytes() == b"\xff\xd8"
    return cv2.imdecode(buf, _REDUCED[shrink] if is_jpeg and shrink in _REDUCED else cv2.IMREAD_COLOR)
