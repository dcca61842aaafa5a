"""Pictures and videos: the optical-flow colour wheel, flow legends, episode strips, captioned
evaluation frames, the open-loop prediction figure, and writing PNG / MP4 (H.264) / GIF files.
Every image here is ``(H, W, 3)`` uint8 RGB; videos are ``(T, H, W, 3)``.

Flow colour coding: the Middlebury coding of Baker et al., "A Database and Evaluation
Methodology for Optical Flow" (IJCV 2011): the direction of a flow vector picks the hue on a
wheel of 55 colours built from six ramps (red-yellow 15, yellow-green 6, green-cyan 4,
cyan-blue 11, blue-magenta 13, magenta-red 6), its length (relative to ``max_flow``) the
saturation: white is no motion, a full colour is ``max_flow`` pixels; longer vectors are
darkened. With image axes (x right, y down), motion to the right is red, down is
orange-yellow, left is cyan-blue, up is blue-violet.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from lpsdata.errors import LpsError

# ---------------------------------------------------------------------------------- colour wheel
_RAMPS = (15, 6, 4, 11, 13, 6)  # RY, YG, GC, CB, BM, MR


def color_wheel() -> np.ndarray:
    """The 55 colours of the Middlebury wheel, ``(55, 3)`` float32 in [0, 255], RGB."""
    cols = []
    # each ramp holds one channel at 255 and moves another linearly, in hue order
    ramps = (
        lambda t: (255.0, np.floor(255 * t), 0.0),
        lambda t: (255 - np.floor(255 * t), 255.0, 0.0),
        lambda t: (0.0, 255.0, np.floor(255 * t)),
        lambda t: (0.0, 255 - np.floor(255 * t), 255.0),
        lambda t: (np.floor(255 * t), 0.0, 255.0),
        lambda t: (255.0, 0.0, 255 - np.floor(255 * t)),
    )
    for ramp, n in zip(ramps, _RAMPS):
        for i in range(n):
            cols.append(ramp(i / n))
    return np.array(cols, np.float32)


_WHEEL = color_wheel()


def robust_max(flow: np.ndarray, q: float = 99.0) -> float:
    """A colour scale for a sequence: the ``q``-th percentile of the flow magnitude (1.0 when the
    flow is all zero), so a few outliers do not wash every other vector out."""
    mag = np.linalg.norm(np.asarray(flow, np.float32), axis=-1)
    m = float(np.percentile(mag, q)) if mag.size else 0.0
    return m if m > 1e-6 else 1.0


def flow_to_color(flow: np.ndarray, max_flow: float | None = None) -> np.ndarray:
    """Flow ``(..., H, W, 2)`` in pixels -> ``(..., H, W, 3)`` uint8 RGB in the Middlebury coding.

    ``max_flow``: the magnitude drawn at full saturation (default: :func:`robust_max`)."""
    flow = np.asarray(flow, np.float32)
    if flow.shape[-1] != 2:
        raise ValueError(f"flow must end in 2 components (dx, dy), got shape {flow.shape}")
    max_flow = robust_max(flow) if max_flow is None else float(max_flow)
    u, v = flow[..., 0] / max_flow, flow[..., 1] / max_flow
    bad = ~np.isfinite(u) | ~np.isfinite(v)
    u, v = np.where(bad, 0, u), np.where(bad, 0, v)
    rad = np.sqrt(u * u + v * v)
    ncols = len(_WHEEL)
    angle = np.arctan2(-v, -u) / np.pi  # (-1, 1]: 1 at +x, wrapping through the wheel
    fk = (angle + 1) / 2 * (ncols - 1)
    k0 = np.floor(fk).astype(np.int64) % ncols
    k1 = (k0 + 1) % ncols
    f = (fk - np.floor(fk))[..., None]
    col = ((1 - f) * _WHEEL[k0] + f * _WHEEL[k1]) / 255.0
    r = rad[..., None]
    inside = r <= 1
    col = np.where(inside, 1 - r * (1 - col), col * 0.75)  # saturation by length; beyond: darker
    col[bad] = 0
    return np.clip(np.floor(255 * col), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------- drawing
def put_text(img: np.ndarray, text: str, xy: tuple[int, int], scale: float = 0.4, color=(0, 0, 0)) -> np.ndarray:
    """Draw ``text`` with its baseline-left at ``xy`` (in place; returns ``img``)."""
    cv2.putText(img, text, xy, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)
    return img


def put_label(img: np.ndarray, text: str, xy: tuple[int, int], scale: float = 0.35,
              color=(255, 255, 255), band=(0, 0, 0), alpha: float = 0.6) -> np.ndarray:
    """Text readable on any background (white flow cells, dark frames): ``color`` on a dark
    band (``band`` blended at ``alpha``) just around it. Baseline-left at ``xy``; in place;
    returns ``img``."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = xy
    y0, y1 = max(0, y - th - 2), min(img.shape[0], y + base)
    x0, x1 = max(0, x - 2), min(img.shape[1], x + tw + 2)
    region = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = (region * (1 - alpha) + np.asarray(band, np.float32) * alpha).astype(np.uint8)
    cv2.putText(img, text, xy, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)
    return img


def upscale(img: np.ndarray, factor: int) -> np.ndarray:
    """Nearest-neighbour enlargement of ``(H, W, C)`` or ``(T, H, W, C)`` by an integer factor,
    so that 64-128 px frames stay crisp when shown."""
    if factor <= 1:
        return img
    return np.repeat(np.repeat(img, factor, axis=-3), factor, axis=-2)


def flow_legend(size: int = 128, max_flow: float = 1.0, label: bool = True) -> np.ndarray:
    """The colour wheel as a legend: ``(size + text, size, 3)`` uint8, white outside the disk, the
    disk's rim at ``max_flow`` pixels, with the image axes and the scale written below."""
    c = (size - 1) / 2
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    uv = np.stack([(xx - c) / c, (yy - c) / c], -1)
    img = flow_to_color(uv, max_flow=1.0)
    outside = np.linalg.norm(uv, axis=-1) > 1
    img[outside] = 255
    ci = int(round(c))
    cv2.line(img, (ci, 2), (ci, size - 3), (90, 90, 90), 1)
    cv2.line(img, (2, ci), (size - 3, ci), (90, 90, 90), 1)
    fs = max(0.3, size / 400)
    put_text(img, "+x", (size - int(22 * fs / 0.32), ci - 4), fs)
    put_text(img, "+y", (ci + 4, size - 4), fs)
    if not label:
        return img
    band = np.full((int(34 * fs / 0.32), size, 3), 255, np.uint8)
    put_text(band, "flow legend", (2, int(12 * fs / 0.32)), fs)
    put_text(band, f"rim = {max_flow:.3g} px", (2, int(27 * fs / 0.32)), fs)
    return np.concatenate([img, band], 0)


def pad_to(img: np.ndarray, h: int, w: int, value: int = 255) -> np.ndarray:
    """Pad ``(H, W, 3)`` at the bottom/right to ``(h, w, 3)``."""
    out = np.full((h, w, 3), value, np.uint8)
    out[: img.shape[0], : img.shape[1]] = img[:h, :w]
    return out


def _stack(images: Sequence[np.ndarray], axis: int, gap: int, value: int) -> np.ndarray:
    """Images along ``axis`` (1: side by side, top-aligned; 0: one above the other,
    left-aligned), padded to the largest extent across it, ``gap`` pixels apart."""
    across = max(i.shape[1 - axis] for i in images)
    parts = []
    for k, im in enumerate(images):
        if k:
            parts.append(np.full((gap, across, 3) if axis == 0 else (across, gap, 3), value, np.uint8))
        parts.append(pad_to(im, *((im.shape[0], across) if axis == 0 else (across, im.shape[1])), value))
    return np.concatenate(parts, axis)


def hstack(images: Sequence[np.ndarray], gap: int = 4, value: int = 255) -> np.ndarray:
    """Images side by side, top-aligned, separated by ``gap`` pixels."""
    return _stack(images, 1, gap, value)


def vstack(images: Sequence[np.ndarray], gap: int = 4, value: int = 255) -> np.ndarray:
    """Images one above the other, left-aligned, separated by ``gap`` pixels."""
    return _stack(images, 0, gap, value)


def title_bar(text: str, width: int, scale: float = 0.4) -> np.ndarray:
    bar = np.full((int(20 * scale / 0.4), width, 3), 255, np.uint8)
    return put_text(bar, text, (3, int(14 * scale / 0.4)), scale)


def pick_indices(n: int, k: int) -> np.ndarray:
    """At most ``k`` evenly spaced indices of ``range(n)``, first and last included."""
    if n <= k:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(int))


def episode_strip(frames: np.ndarray, max_frames: int = 8, factor: int = 1, labels: Sequence[str] | None = None) -> np.ndarray:
    """A row of at most ``max_frames`` evenly spaced frames of ``(T, H, W, 3)``, each labelled."""
    idx = pick_indices(len(frames), max_frames)
    tiles = []
    for j, i in enumerate(idx):
        tile = upscale(np.ascontiguousarray(frames[i]), factor).copy()
        if labels is not None:
            put_label(tile, labels[j], (3, 12), 0.35)
        tiles.append(tile)
    return hstack(tiles)


def display_factor(h: int, target: int = 128) -> int:
    """Integer upscale that brings a side of ``h`` pixels to at least ``target``."""
    return max(1, math.ceil(target / max(h, 1)))


def flow_figure(
    frames: np.ndarray, flow: np.ndarray, title: str = "", max_frames: int = 8, max_flow: float | None = None
) -> np.ndarray:
    """One image: a row of frames, below each its flow to the next frame, a legend at the right.

    frames: ``(T, H, W, 3)`` uint8; flow: ``(T, H, W, 2)`` pixels (``flow[t]``: t -> t+1)."""
    assert frames.shape[:3] == flow.shape[:3], (frames.shape, flow.shape)
    T, H = len(frames), frames.shape[1]
    max_flow = robust_max(flow[: max(T - 1, 1)]) if max_flow is None else max_flow
    n = max(T - 1, 1)  # the last frame has no flow: show pairs only
    idx = pick_indices(n, max_frames)
    factor = display_factor(H)
    labels = [f"t={i}" for i in idx]
    colors = flow_to_color(flow[idx], max_flow)
    row1 = episode_strip(frames[idx], len(idx), factor, labels)
    row2 = episode_strip(colors, len(idx), factor, [f"{i}->{i + 1}" for i in idx] if T > 1 else labels)
    legend = flow_legend(max(96, min(160, 2 * H * factor // 2)), max_flow)
    body = hstack([vstack([row1, row2]), legend], gap=8)
    return vstack([title_bar(title, body.shape[1]), body], gap=0) if title else body


def flow_video_frames(frames: np.ndarray, flow: np.ndarray, title: str = "", max_flow: float | None = None) -> np.ndarray:
    """Video frames: ``[frame t | flow t -> t+1 | legend]`` for each t, one colour scale for all.

    Returns ``(T, H', W', 3)`` uint8."""
    assert frames.shape[:3] == flow.shape[:3], (frames.shape, flow.shape)
    T, H = len(frames), frames.shape[1]
    max_flow = robust_max(flow[: max(T - 1, 1)]) if max_flow is None else max_flow
    factor = display_factor(H, 192)
    legend = flow_legend(min(160, H * factor), max_flow)
    colors = flow_to_color(flow, max_flow)
    out = []
    for t in range(T):
        body = hstack([upscale(frames[t], factor), upscale(colors[t], factor), legend], gap=6)
        text = f"{title}  t={t}/{T - 1}" if title else f"t={t}/{T - 1}"
        out.append(vstack([title_bar(text, body.shape[1]), body], gap=0))
    return np.stack(out)


# ---------------------------------------------------------------------------------- evaluation frames
CAPTION_SCALE = 0.5
CAPTION_LINE = 20  # pixels per caption line at CAPTION_SCALE


def caption_frame(frame: np.ndarray, lines: Sequence[str], min_height: int = 256, min_width: int = 384, band_lines: int = 3,
                  scores: np.ndarray | None = None, chosen: int | None = None,
                  score_strip: bool | None = None) -> np.ndarray:
    """An evaluation video frame: ``frame`` (camera images side by side) enlarged by an integer
    factor (nearest neighbour) to at least ``min_height`` x ``min_width`` pixels, under a dark band holding
    ``band_lines`` lines of white text (``lines``, at most that many) and, when ``scores`` is
    given, a strip of one bar per sampled plan (height: its score between the lowest and the
    highest) with the ``chosen`` plan in yellow. ``score_strip`` keeps the strip's room on
    frames without scores (default: only when ``scores`` is given), so that every frame of a
    video has the same size."""
    factor = max(display_factor(frame.shape[0], min_height), display_factor(frame.shape[1], min_width))
    img = upscale(np.ascontiguousarray(frame), factor)
    w = img.shape[1]
    strip = 18 if (scores is not None if score_strip is None else score_strip) else 0
    band = np.full((band_lines * CAPTION_LINE + 6 + strip, w, 3), 24, np.uint8)
    for i, line in enumerate(list(lines)[:band_lines]):
        tw = cv2.getTextSize(line, cv2.FONT_HERSHEY_SIMPLEX, CAPTION_SCALE, 1)[0][0]
        scale = CAPTION_SCALE * min(1.0, (w - 12) / max(tw, 1))  # a long line on a narrow frame: smaller, not cut
        put_text(band, line, (6, (i + 1) * CAPTION_LINE), scale, (255, 255, 255))
    if strip and scores is not None and len(scores):
        sc = np.asarray(scores, np.float64)
        lo, hi = float(sc.min()), float(sc.max())
        y1, y0 = band.shape[0] - 3, band.shape[0] - strip
        bw = max(1, min(8, (w - 12) // len(sc)))
        for k, v in enumerate(sc):
            top = y1 - int(round((v - lo) / (hi - lo) * (y1 - y0))) if hi > lo else y0
            x = 6 + k * bw
            col = (255, 210, 0) if k == chosen else (140, 140, 140)
            band[top : y1 + 1, x : x + max(1, bw - 1)] = col
    return np.concatenate([band, img], 0)


# ---------------------------------------------------------------------------------- open-loop figure
ERROR_MAX = 0.5  # |imagined - truth| (pixels in [0, 1]) drawn at the top of the colour map


def error_map(pred: np.ndarray, truth: np.ndarray, vmax: float = ERROR_MAX) -> np.ndarray:
    """Per-pixel ``|pred - truth|`` (channel mean, uint8 images) as an inferno-coloured image:
    black is exact, yellow-white is ``vmax`` or more."""
    err = np.abs(pred.astype(np.float32) - truth.astype(np.float32)).mean(-1) / 255.0
    gray = np.clip(err / vmax * 255, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(gray, cv2.COLORMAP_INFERNO)[..., ::-1].copy()


def open_loop_figure(context: np.ndarray, truth: np.ndarray, pred: np.ndarray, title: str = "",
                     min_tile: int = 64) -> np.ndarray:
    """One window of an open-loop prediction: three labelled rows, ``truth`` (the ``C``
    context frames the model filtered, then the ``H`` real frames that followed), ``imagined``
    (the model's ``H`` frames, imagined from the last context state with the real actions) and
    ``|error|`` (:func:`error_map`, with each step's image MSE written on it); columns
    labelled ``t-C+1 .. t`` (context) and ``+1 .. +H``.

    context ``(C, S, S, 3)``, truth and pred ``(H, S, S, 3)``, uint8."""
    assert truth.shape == pred.shape and context.shape[1:] == truth.shape[1:], (context.shape, truth.shape, pred.shape)
    f = display_factor(truth.shape[1], min_tile)
    ctx = [upscale(c, f) for c in context]
    tru = [upscale(t, f) for t in truth]
    prd = [upscale(p, f) for p in pred]
    mse = ((pred.astype(np.float32) - truth.astype(np.float32)) / 255.0) ** 2
    err = []
    for k in range(len(pred)):
        tile = upscale(error_map(pred[k], truth[k]), f)
        err.append(put_label(tile, f"{mse[k].mean():.3f}", (2, tile.shape[0] - 4), 0.33))
    blank = np.full_like(tru[0], 235)
    C, H = len(ctx), len(tru)
    gap = 2

    def row(label: str, left: list[np.ndarray], right: list[np.ndarray]) -> np.ndarray:
        name = np.full((right[0].shape[0], 64, 3), 255, np.uint8)
        put_text(name, label, (3, name.shape[0] // 2 + 4), 0.38)
        return hstack([name, hstack(left, gap), hstack(right, gap)], gap=8)

    rows = [row("truth", ctx, tru), row("imagined", [blank] * C, prd), row("|error|", [blank] * C, err)]
    tw = tru[0].shape[1] + gap
    head = np.full((16, rows[0].shape[1], 3), 255, np.uint8)
    for k in range(C):
        put_text(head, "t" if k == C - 1 else f"t-{C - 1 - k}", (64 + 8 + k * tw + 2, 12), 0.33)
    x0 = 64 + 8 + C * tw - gap + 8
    for k in range(H):
        put_text(head, f"+{k + 1}", (x0 + k * tw + 2, 12), 0.33)
    top = title_bar(f"{title}   context {C} | imagined {H}   |error| colour: 0 .. {ERROR_MAX} (MSE written)"
                    if title else f"context {C} | imagined {H}", rows[0].shape[1])
    return vstack([top, head, *rows], gap=2)


# ---------------------------------------------------------------------------------- files
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".mp4", ".gif", ".avi")


def write_image(img: np.ndarray, path: str | os.PathLike) -> Path:
    """Write ``(H, W, 3)`` uint8 RGB as PNG/JPEG (the parent directory is created)."""
    path = Path(path)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise LpsError(f"{path}: image files must end in {', '.join(IMAGE_SUFFIXES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(img[..., ::-1])):
        raise LpsError(f"{path}: could not write the image")
    return path


def write_video(frames: np.ndarray | Iterable[np.ndarray], path: str | os.PathLike, fps: float = 10.0) -> Path:
    """Write ``(T, H, W, 3)`` uint8 RGB frames (an array or any iterable, encoded as they come)
    as ``.mp4`` (H.264, yuv420p: what browsers, VS Code and every player show), ``.avi``
    (Motion JPEG) or ``.gif`` (Pillow, looping).

    Frames are padded with black to even sizes (yuv420p needs them). The file appears whole or
    not at all: it is written under a temporary name and renamed."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise LpsError(f"{path}: video files must end in {', '.join(VIDEO_SUFFIXES)}")
    if fps <= 0:
        raise LpsError(f"fps must be > 0, not {fps}")
    it = iter(frames)
    first = next(it, None)
    if first is None:
        raise LpsError(f"{path}: no frames to write")
    first = np.asarray(first)

    def checked(f: np.ndarray) -> np.ndarray:
        f = np.asarray(f)
        if f.shape != first.shape or f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
            raise ValueError("write_video needs frames of one shape (H, W, 3), dtype uint8")
        return f

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{suffix}")
    try:
        if suffix == ".gif":
            from PIL import Image

            imgs = [Image.fromarray(checked(f)) for f in [first, *it]]
            imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=max(1, round(1000 / fps)), loop=0)
        else:
            _encode(tmp, (checked(f) for f in [first, *it]), first.shape[0], first.shape[1], fps, suffix)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return path


def _encode(tmp: Path, frames: Iterable[np.ndarray], h: int, w: int, fps: float, suffix: str) -> None:
    """PyAV encoder: H.264 yuv420p in mp4 (moov atom first, so browsers play while loading) or
    Motion JPEG in avi."""
    he, we = h + h % 2, w + w % 2
    options = {"movflags": "+faststart"} if suffix == ".mp4" else {}
    with av.open(str(tmp), mode="w", options=options) as container:
        if suffix == ".mp4":
            stream = container.add_stream("h264", rate=Fraction(fps).limit_denominator(1001))
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": "18", "preset": "medium"}  # sharp text and edges on sim frames
        else:
            stream = container.add_stream("mjpeg", rate=Fraction(fps).limit_denominator(1001))
            stream.pix_fmt = "yuvj420p"
        stream.width, stream.height = we, he
        for f in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(pad_to(f, he, we, 0)), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
