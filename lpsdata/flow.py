"""Optical flow: a registry of methods and the ``lps flow compute`` stage.

Flow is the embodiment-agnostic action of the world model's pretraining, so every dataset of a
store gets ``data/flow_<camera>`` next to ``data/image_<camera>``.

Contract of the stored array
----------------------------
``flow_<camera>`` has shape ``(N, H, W, 2)``: ``flow[t, y, x] = (dx, dy)`` moves pixel ``(x, y)``
of frame ``t`` to ``(x + dx, y + dy)`` in frame ``t + 1``, in pixels of the *stored* image size
(``dx`` along the width, ``dy`` down the height, top-left origin). ``flow[t]`` is all zeros at each
episode's last frame (there is no next frame).

Stored dtype and quantization (measured by ``benchmarks/flow_accuracy.py``)
---------------------------------------------------------------------------
The default stored dtype is **float16** (``scale`` 1.0: raw values are pixels). Its rounding error
is relative, half a unit in the last place: <= 2**-11 * |flow|, i.e. at most 0.00049 px below 1 px
of motion, 0.0039 px at 8 px, 0.0078 px at 16-32 px. Measured on the benchmark's dis-medium flows
(64-128 px): max 0.0039 px, RMS 0.0006 px. The methods' own end-point errors against exact ground
truth are 0.14-0.7 px (dis-medium 0.3-0.7), 100x the RMS, and float16 halves the disk and
loader traffic of float32 (64 KB raw per 128x128 frame instead of 128 KB; blosc-lz4 stores
~43 KB). It has another virtue: a reader that forgets to decode still gets pixels.
``--dtype int16`` stores ``round(flow * 64)`` (``scale`` = 1/64 px): a uniform error of at most
1/128 px (measured: max 0.0078 px, RMS 0.0045 px) at every magnitude, clipped at +-512 px.
Always read flow through :func:`read_flow` or :func:`decode_flow` so that neither matters.

Progress and resumption
-----------------------
``meta/flow_done_<camera>`` (E,) bool marks the episodes whose flow rows are committed. Per
episode the rows are written first and the flag second, so a kill at any moment leaves at most
a few episodes with rows but no flag, and those are recomputed. The worker that computed an
episode writes the chunk files that lie wholly inside it (no other episode has rows there, and
no committed row is touched); the one writer process - the holder of the dataset's lock - merges
the chunks shared with neighbouring episodes (each rewritten whole, then renamed into place) and
sets the flags, in episode order. Chunks are written as files of zarr's own layout
(:mod:`lpsdata.chunks`), which keeps the writer's share of the work small enough for two workers
to use two cores. Every
episode is computed by a fresh OpenCV object, single-threaded, so its flow depends on its frames
only, and a resumed run (or one with more workers) yields exactly the arrays of an uninterrupted
one. The method, its parameters and the dtype are recorded in the dataset attribute
``flow = {camera: {...}}``; continuing with another method, other parameters or another dtype is
refused unless ``overwrite=True`` (which deletes the old flow first).
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing as mp
import os
import queue
import shlex
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import cv2
import numpy as np
import yaml

from lpsdata.chunks import ChunkCache, frame_reader, frame_writer
from lpsdata.errors import LpsError
from lpsdata.schema import flow_key, image_key

if TYPE_CHECKING:
    from lpsdata.store import Dataset

# lpsdata.store (zarr + polars) is imported inside the functions that need it: spawned workers
# import this module and only read and write chunk files (lpsdata.chunks).

FlowFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A flow method: ``(prev, next) -> (H, W, 2) float32``; frames are ``(H, W, 3)`` RGB or
``(H, W)`` grayscale uint8."""

DEFAULT_METHOD = "dis-medium"
DEFAULT_DTYPE = "float16"

# stored dtype -> pixels per raw unit
STORED_DTYPES: dict[str, float] = {"float16": 1.0, "int16": 1.0 / 64}
INT16_LIMIT = 32767

CONVENTION = (
    "flow[t] maps frame t to frame t+1: (dx, dy) in pixels of the stored image, "
    "top-left origin; zero at each episode's last frame"
)


# ---------------------------------------------------------------------------------- methods
def to_gray(frame: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` RGB or ``(H, W)`` uint8 -> ``(H, W)`` uint8 grayscale (the input of every method)."""
    if frame.ndim == 2:
        return np.ascontiguousarray(frame)
    if frame.ndim == 3 and frame.shape[2] == 1:
        return np.ascontiguousarray(frame[..., 0])
    if frame.ndim == 3 and frame.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an (H, W, 3) or (H, W) frame, got shape {frame.shape}")


@dataclass(frozen=True)
class FlowMethod:
    """One entry of the registry: a name, its default parameters and a builder."""

    name: str
    description: str
    defaults: dict[str, Any]
    build: Callable[[dict[str, Any]], Callable[[np.ndarray, np.ndarray], np.ndarray]]
    """``params -> fn(gray_prev, gray_next) -> (H, W, 2) float32``; may raise LpsError."""
    available: Callable[[], str | None] = field(default=lambda: None)
    """``None`` when usable here, else the reason it is not."""
    min_side: int = 1
    """The larger image side must be at least this many pixels (DIS refuses smaller images)."""

    def check_size(self, h: int, w: int, where: str = "images") -> None:
        if max(h, w) < self.min_side:
            raise LpsError(f"{where} of {h}x{w} px are too small for flow method {self.name!r} (it needs a side >= {self.min_side} px)")


METHODS: dict[str, FlowMethod] = {}


def register(method: FlowMethod) -> FlowMethod:
    """Add a method to the registry (by name)."""
    METHODS[method.name] = method
    return method


_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


def _dis_defaults(preset: str) -> dict[str, Any]:
    d = cv2.DISOpticalFlow_create(_DIS_PRESETS[preset])
    return {
        "finest_scale": int(d.getFinestScale()),
        "patch_size": int(d.getPatchSize()),
        "patch_stride": int(d.getPatchStride()),
        "gradient_descent_iterations": int(d.getGradientDescentIterations()),
        "variational_refinement_iterations": int(d.getVariationalRefinementIterations()),
        "variational_refinement_alpha": float(d.getVariationalRefinementAlpha()),
        "variational_refinement_delta": float(d.getVariationalRefinementDelta()),
        "variational_refinement_gamma": float(d.getVariationalRefinementGamma()),
        "use_mean_normalization": bool(d.getUseMeanNormalization()),
        "use_spatial_propagation": bool(d.getUseSpatialPropagation()),
    }


def _build_dis(preset: str) -> Callable[[dict[str, Any]], Callable[[np.ndarray, np.ndarray], np.ndarray]]:
    def build(p: dict[str, Any]):
        # Every parameter is set explicitly: the recorded parameters fully determine the result.
        d = cv2.DISOpticalFlow_create(_DIS_PRESETS[preset])
        d.setFinestScale(int(p["finest_scale"]))
        d.setPatchSize(int(p["patch_size"]))
        d.setPatchStride(int(p["patch_stride"]))
        d.setGradientDescentIterations(int(p["gradient_descent_iterations"]))
        d.setVariationalRefinementIterations(int(p["variational_refinement_iterations"]))
        d.setVariationalRefinementAlpha(float(p["variational_refinement_alpha"]))
        d.setVariationalRefinementDelta(float(p["variational_refinement_delta"]))
        d.setVariationalRefinementGamma(float(p["variational_refinement_gamma"]))
        d.setUseMeanNormalization(bool(p["use_mean_normalization"]))
        d.setUseSpatialPropagation(bool(p["use_spatial_propagation"]))

        def dis(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
            return d.calc(prev, nxt, None)

        return dis

    return build


for _preset, _what in (
    ("ultrafast", "DIS (Kroeger et al. 2016), ultrafast preset: no variational refinement"),
    ("fast", "DIS, fast preset"),
    ("medium", "DIS, medium preset: finest scale 1, stride 3 (the default method)"),
):
    register(FlowMethod(f"dis-{_preset}", _what, _dis_defaults(_preset), _build_dis(_preset), min_side=12))

# OpenCV's DIS picks its pyramid from the image size and raises a preset's finest scale to what
# the image allows: at 64-84 px dis-medium ends at half resolution and dis-fast/ultrafast run at
# full resolution; at 128 px dis-fast/ultrafast end at quarter resolution. The medium preset at
# full resolution halves dis-medium's error at 64-128 px for ~4x its time
# (benchmarks/flow_accuracy.py).
register(
    FlowMethod(
        "dis-fine",
        "DIS medium preset refined down to full resolution (finest scale 0): most accurate DIS",
        {**_dis_defaults("medium"), "finest_scale": 0},
        _build_dis("medium"),
        min_side=12,
    )
)


def _build_farneback(p: dict[str, Any]):
    args = (
        float(p["pyr_scale"]), int(p["levels"]), int(p["winsize"]), int(p["iterations"]),
        int(p["poly_n"]), float(p["poly_sigma"]), int(p["flags"]),
    )

    def farneback(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        return cv2.calcOpticalFlowFarneback(prev, nxt, None, *args)

    return farneback


register(
    FlowMethod(
        "farneback",
        "Farneback polynomial expansion (OpenCV), 3 levels, window 15",
        {"pyr_scale": 0.5, "levels": 3, "winsize": 15, "iterations": 3, "poly_n": 5, "poly_sigma": 1.2, "flags": 0},
        _build_farneback,
    )
)


def _tvl1_missing() -> str | None:
    if hasattr(cv2, "optflow") and hasattr(cv2.optflow, "DualTVL1OpticalFlow_create"):
        return None
    return (
        f"flow method 'tvl1' needs OpenCV's contrib module (cv2.optflow), which the installed "
        f"OpenCV {cv2.__version__} lacks: install the matching opencv-contrib-python in place of "
        "opencv-python (one cv2 wheel only), or choose another method"
    )


def _build_tvl1(p: dict[str, Any]):
    missing = _tvl1_missing()
    if missing:
        raise LpsError(missing)
    t = cv2.optflow.DualTVL1OpticalFlow_create(
        tau=float(p["tau"]), lambda_=float(p["lambda"]), theta=float(p["theta"]), nscales=int(p["nscales"]),
        warps=int(p["warps"]), epsilon=float(p["epsilon"]), innnerIterations=int(p["inner_iterations"]),
        outerIterations=int(p["outer_iterations"]), scaleStep=float(p["scale_step"]),
    )

    def tvl1(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        return t.calc(prev, nxt, None)

    return tvl1


register(
    FlowMethod(
        "tvl1",
        "Dual TV-L1 (Zach et al. 2007), needs opencv-contrib-python",
        {"tau": 0.25, "lambda": 0.15, "theta": 0.3, "nscales": 5, "warps": 5, "epsilon": 0.01,
         "inner_iterations": 30, "outer_iterations": 10, "scale_step": 0.8},
        _build_tvl1,
        _tvl1_missing,
    )
)


def method_names() -> list[str]:
    return list(METHODS)


# The still-pixel gate, a parameter of every method (recorded only when on, so that flow
# computed without it keeps its recorded settings). A fixed camera's static scene should have
# zero flow, but every method spreads some of the moving arm's flow over the blank table around
# it (benchmarks/flow_background.py measures how much). The gate zeroes the flow of pixels whose
# grey level changes by at most ``still_threshold`` between the two frames anywhere within
# ``still_radius`` pixels: nothing there moved that the camera could see.
GATE_PARAMS = {"still_threshold": 0.0, "still_radius": 2}


def resolve_method(name: str, params: dict[str, Any] | None = None) -> tuple[FlowMethod, dict[str, Any]]:
    """Look a method up and merge parameter overrides into its defaults; raises LpsError for an
    unknown method, an unknown parameter, or a method this installation cannot run. The
    still-pixel gate's parameters (:data:`GATE_PARAMS`) apply to every method and appear in the
    result only when the gate is on (``still_threshold > 0``)."""
    if name not in METHODS:
        raise LpsError(f"unknown flow method {name!r} (choose from: {', '.join(METHODS)})")
    m = METHODS[name]
    params = dict(params or {})
    unknown = sorted(set(params) - set(m.defaults) - set(GATE_PARAMS))
    if unknown:
        raise LpsError(f"flow method {name!r} has no parameter(s) {unknown} (it has {sorted([*m.defaults, *GATE_PARAMS])})")
    gate = {k: params.pop(k, v) for k, v in GATE_PARAMS.items()}
    try:
        gate = {"still_threshold": float(gate["still_threshold"]), "still_radius": int(gate["still_radius"])}
    except (TypeError, ValueError):
        raise LpsError(f"flow parameters still_threshold / still_radius must be numbers, got {gate}") from None
    if gate["still_threshold"] < 0 or gate["still_radius"] < 0:
        raise LpsError(f"flow parameters still_threshold / still_radius must be >= 0, got {gate}")
    missing = m.available()
    if missing:
        raise LpsError(missing)
    return m, {**m.defaults, **params, **(gate if gate["still_threshold"] > 0 else {})}


def parse_params(items: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` (the command line's ``--param``) -> a dict; values are read as
    YAML scalars (``8`` an int, ``0.5`` a float, ``true`` a bool)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise LpsError(f"flow parameter {item!r} is not KEY=VALUE")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise LpsError(f"flow parameter {item!r}: {value!r} is not a value") from None
    return out


def still_gate(prev: np.ndarray, nxt: np.ndarray, flow: np.ndarray, threshold: float, radius: int) -> np.ndarray:
    """``flow`` with zeros where no grey level within ``radius`` px changed by more than
    ``threshold`` between the gray frames ``prev`` and ``nxt`` (in place; returned)."""
    changed = (cv2.absdiff(prev, nxt) > threshold).astype(np.uint8)
    if radius > 0:
        changed = cv2.dilate(changed, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)))
    flow[changed == 0] = 0.0
    return flow


def get_method(name: str = DEFAULT_METHOD, **params: Any) -> FlowFn:
    """A ready flow function ``(prev, next) -> (H, W, 2) float32`` for RGB or gray uint8 frames.

    The returned function holds an OpenCV object: build one per process/thread."""
    m, p = resolve_method(name, params)
    fn = m.build({k: v for k, v in p.items() if k not in GATE_PARAMS})
    threshold, radius = p.get("still_threshold", 0.0), p.get("still_radius", 0)

    def flow(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        a, b = to_gray(prev), to_gray(nxt)
        if a.shape != b.shape:
            raise ValueError(f"frames differ in size: {a.shape} vs {b.shape}")
        m.check_size(*a.shape[:2])
        out = fn(a, b)
        return still_gate(a, b, out, threshold, radius) if threshold > 0 else out

    flow.__name__ = name.replace("-", "_")
    return flow


def episode_flow(frames: np.ndarray, fn: FlowFn | str = DEFAULT_METHOD, params: dict[str, Any] | None = None) -> np.ndarray:
    """Flow of one episode.

    frames: ``(T, H, W, 3)`` RGB (or ``(T, H, W)`` gray) uint8. Returns ``(T, H, W, 2)`` float32
    with ``out[t]`` the flow ``t -> t+1`` and ``out[T-1] = 0``.

    ``fn`` is a method name (a fresh OpenCV object is built for this episode) or a function from
    :func:`get_method`. A reused DIS object is not a pure function: at some sizes (40, 84 px) its
    result depends by up to 0.04 px on the previous call's buffers, so the compute stage builds one
    object per episode, which makes an episode's flow depend on its frames only."""
    if isinstance(fn, str):
        fn = get_method(fn, **(params or {}))
    T = len(frames)
    h, w = frames.shape[1:3]
    out = np.zeros((T, h, w, 2), np.float32)
    if T < 2:
        return out
    gray = [to_gray(f) for f in frames]  # each frame converted once, shared by two pairs
    for t in range(T - 1):
        out[t] = fn(gray[t], gray[t + 1])
    return out


# ---------------------------------------------------------------------------------- encoding
def encode_flow(flow: np.ndarray, dtype: str = DEFAULT_DTYPE) -> np.ndarray:
    """Pixels (float32, ``(..., 2)``) -> the stored raw dtype (see the module docstring)."""
    if dtype not in STORED_DTYPES:
        raise LpsError(f"unknown flow dtype {dtype!r} (choose from: {', '.join(STORED_DTYPES)})")
    if dtype == "float16":
        flow = np.ascontiguousarray(flow, np.float32)
        if flow.size and hasattr(cv2, "convertFp16"):  # 10x numpy's astype, same rounding
            return cv2.convertFp16(flow.reshape(-1, 2)).view(np.float16).reshape(flow.shape)
        return flow.astype(np.float16)
    q = np.rint(np.asarray(flow, np.float32) / STORED_DTYPES[dtype])
    return np.clip(q, -INT16_LIMIT, INT16_LIMIT).astype(np.int16)


def decode_flow(raw: np.ndarray, attrs: dict[str, Any]) -> np.ndarray:
    """Raw stored flow -> float32 pixels of the stored image size.

    ``attrs`` is the per-camera entry of the dataset attribute ``flow`` (``ds.attrs["flow"][cam]``),
    which holds ``dtype`` and ``scale``."""
    scale = float(attrs.get("scale", 1.0))
    out = np.asarray(raw, dtype=np.float32)
    return out * np.float32(scale) if scale != 1.0 else out


def flow_attrs(ds: Dataset, cam: str) -> dict[str, Any]:
    """The recorded settings of ``flow_<cam>`` (method, params, dtype, scale, ...); LpsError if none."""
    entry = (ds.attrs.get("flow") or {}).get(cam)
    if not entry or not ds.has(flow_key(cam)):
        raise LpsError(f"dataset {ds.name!r} has no flow for camera {cam!r}: run `{flow_compute_command(ds, cam)}`")
    return entry


def flow_done_key(cam: str) -> str:
    """Name of the per-episode commit flags of ``flow_<cam>`` (under ``meta/``)."""
    return f"flow_done_{cam}"


def flow_done(ds: Dataset, cam: str) -> np.ndarray:
    """``(E,)`` bool: episodes whose ``flow_<cam>`` rows are committed."""
    key = flow_done_key(cam)
    if key not in ds.group["meta"]:
        return np.zeros(ds.num_episodes, bool)
    done = np.asarray(ds.group["meta"][key][:], bool)[: ds.num_episodes]
    return np.pad(done, (0, ds.num_episodes - len(done)))


def flow_compute_command(ds: Dataset, cam: str) -> str:
    """The command that computes ``flow_<cam>`` of this dataset (what an error about missing flow tells the user to run)."""
    return f"lps flow compute --store {shlex.quote(str(ds.store.path))} --dataset {shlex.quote(ds.name)} --camera {shlex.quote(cam)}"


def require_flow_done(ds: Dataset, cam: str, episodes: Iterable[int] | None = None) -> None:
    """The one "is flow computed?" check (the flow stage's reads, the loader, the world model):
    every episode of ``episodes`` (default: all) must have committed ``flow_<cam>`` rows, else
    :class:`LpsError` names how many are missing, the first five, and the command to run.
    (Rows of episodes not computed hold zeros, which would pass silently.)"""
    n = ds.num_episodes
    eps = np.arange(n) if episodes is None else np.asarray(list(episodes), np.int64).reshape(-1)
    outside = eps[(eps < 0) | (eps >= n)]
    if len(outside):
        raise LpsError(f"dataset {ds.name!r} has {n} episodes; episode {int(outside[0])} does not exist")
    run = f"run `{flow_compute_command(ds, cam)}`"
    if not ds.has(flow_key(cam)):
        raise LpsError(f"dataset {ds.name!r} in {ds.store.path} has no array {flow_key(cam)!r} (flow of camera {cam!r} is not computed): {run}")
    missing = eps[~flow_done(ds, cam)[eps]]
    if len(missing):
        shown = ", ".join(map(str, missing[:5].tolist())) + (", ..." if len(missing) > 5 else "")
        raise LpsError(
            f"dataset {ds.name!r} in {ds.store.path}: flow of camera {cam!r} is not computed for {len(missing)} of "
            f"{len(eps)} episodes (episode(s) [{shown}]): {run}"
        )


def read_flow(ds: Dataset, cam: str, start: int = 0, stop: int | None = None, check: bool = True) -> np.ndarray:
    """Flow of frames ``[start, stop)`` as float32 pixels: ``(T, H, W, 2)``.

    With ``check`` (default) every episode the range touches must have committed flow, else
    LpsError names them (rows of uncomputed episodes hold zeros, which would pass silently)."""
    attrs = flow_attrs(ds, cam)
    stop = ds.num_frames if stop is None else stop
    if check and stop > start:
        ends = ds.episode_ends
        first = int(np.searchsorted(ends, start, side="right"))
        last = min(int(np.searchsorted(ends, stop - 1, side="right")), ds.num_episodes - 1)
        require_flow_done(ds, cam, range(first, last + 1))
    return decode_flow(ds.read(flow_key(cam), start, stop), attrs)


def resize_flow(flow: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize flow ``(..., H, W, 2)`` (pixels) to ``size = (h, w)`` and rescale the vectors, so
    the result is in pixels of the *new* size: ``dx * w / W``, ``dy * h / H``. Area averaging when
    shrinking (e.g. to the world model's 64x64 flow input), linear when growing."""
    flow = np.asarray(flow, np.float32)
    h, w = size
    H, W = flow.shape[-3:-1]
    lead = flow.shape[:-3]
    x = flow.reshape(-1, H, W, 2)
    if (H, W) != (h, w):
        interp = cv2.INTER_AREA if (h <= H and w <= W) else cv2.INTER_LINEAR
        x = np.stack([cv2.resize(f, (w, h), interpolation=interp) for f in x])
    x = x * np.array([w / W, h / H], np.float32)
    return x.reshape(*lead, h, w, 2)


# ---------------------------------------------------------------------------------- compute stage
@dataclass
class FlowTarget:
    """One (dataset, camera) of a compute run and what it did."""

    dataset: str
    camera: str
    episodes_total: int = 0
    episodes_skipped: int = 0
    episodes_computed: int = 0
    frames_computed: int = 0


class FlowTask(NamedTuple):
    """One episode of one (dataset, camera) to compute: what a worker needs to read its frames
    and write its flow (plain values: it is sent to spawned processes)."""

    job: int
    """Position in the run (results come back in this order)."""
    store: str
    dataset: str
    camera: str
    episode: int
    start: int
    """First frame of the episode in the dataset."""
    stop: int
    """One past its last frame."""


# Per-process state of the workers (built once per process: OpenCV objects are not picklable).
_WORKER: dict[str, Any] = {}


def _worker_init(method: str, params: dict[str, Any], dtype: str, threads: int | None) -> None:
    if threads is not None:
        cv2.setNumThreads(threads)
    get_method(method, **params)  # fail early in the worker too
    _WORKER.clear()
    _WORKER.update(method=method, params=params, dtype=dtype, readers={}, encoders={})


def _read_frames(task: FlowTask) -> np.ndarray:
    """The frames of one task's episode, read from the chunk files (committed rows only are
    read, so no lock and no Store are needed; nothing is cached: each frame is read once)."""
    readers = _WORKER["readers"]
    key = (task.store, task.dataset, task.camera)
    if key not in readers:
        readers[key] = frame_reader(task.store, task.dataset, image_key(task.camera), cache=ChunkCache(0))
    return readers[key][task.start : task.stop]


def _encoder(task: FlowTask):
    key = (task.store, task.dataset, task.camera)
    if key not in _WORKER["encoders"]:
        _WORKER["encoders"][key] = frame_writer(task.store, task.dataset, flow_key(task.camera))
    return _WORKER["encoders"][key]


def _worker_episode(task: FlowTask):
    """Read one episode's frames, compute and encode its flow, and write the chunks that lie
    wholly inside the episode (no other episode's rows are in them, and the episode is not
    committed yet, so no lock is needed: a kill leaves them to be recomputed). Returns
    ``(task id, PreparedRows)`` with only the rows of the edge chunks, which the writer merges
    with the neighbouring episodes before it commits this one."""
    flow = episode_flow(_read_frames(task), _WORKER["method"], _WORKER["params"])  # a fresh object per episode
    enc = _encoder(task)
    prepared = enc.prepare(task.start, encode_flow(flow, _WORKER["dtype"]))
    enc.write(dataclasses.replace(prepared, parts=[]), fresh=True)
    return task.job, dataclasses.replace(prepared, whole={})


def _record(method: str, params: dict[str, Any], dtype: str) -> dict[str, Any]:
    return {
        "method": method,
        "params": params,
        "dtype": dtype,
        "scale": STORED_DTYPES[dtype],
        "convention": CONVENTION,
        "opencv": cv2.__version__,
    }


def _same_settings(old: dict[str, Any], new: dict[str, Any]) -> bool:
    return all(old.get(k) == new[k] for k in ("method", "params", "dtype", "scale"))


def compute_flow(
    store_path: str | os.PathLike,
    datasets: Sequence[str] | None = None,
    camera: str | None = None,
    method: str = DEFAULT_METHOD,
    params: dict[str, Any] | None = None,
    workers: int = 1,
    dtype: str = DEFAULT_DTYPE,
    overwrite: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> list[FlowTarget]:
    """Compute ``flow_<camera>`` for every frame of the chosen datasets (default: all) and
    cameras (default: all of each dataset), resuming where an earlier run stopped.

    ``workers`` processes compute (each reads its episodes' frames itself and writes the chunks
    wholly inside its episode); this process merges the shared edge chunks and commits episodes
    in order. Everything is validated before anything is written.
    Returns one :class:`FlowTarget` per (dataset, camera)."""
    from lpsdata.store import Store

    log = log or (lambda msg: None)
    if workers < 1:
        raise LpsError(f"--workers must be >= 1, not {workers}")
    if dtype not in STORED_DTYPES:
        raise LpsError(f"unknown flow dtype {dtype!r} (choose from: {', '.join(STORED_DTYPES)})")
    meth, full_params = resolve_method(method, params)
    get_method(method, **(params or {}))  # builds once: fails here, not in a worker
    record = _record(method, full_params, dtype)
    store_path = str(Path(store_path))

    with Store.open(store_path, mode="a") as s:
        names = list(datasets) if datasets else s.dataset_names
        if not names:
            raise LpsError(f"{store_path}: the store has no datasets")
        dss = [s[n] for n in names]  # unknown names fail here
        targets: list[tuple[Dataset, str]] = []
        for ds in dss:
            cams = ds.spec.cameras
            if not cams:
                raise LpsError(f"dataset {ds.name!r} has no images (no cameras): flow needs image_<camera> arrays")
            if camera is not None and camera not in cams:
                raise LpsError(f"dataset {ds.name!r} has no camera {camera!r} (cameras: {', '.join(cams)})")
            meth.check_size(*ds.spec.image_size, where=f"dataset {ds.name!r}: images")
            for cam in [camera] if camera is not None else cams:
                targets.append((ds, cam))
        # settings check for every target before the first write
        for ds, cam in targets:
            old = (ds.attrs.get("flow") or {}).get(cam)
            if old and not overwrite and flow_done(ds, cam).any() and not _same_settings(old, record):
                what = f"{old.get('method')}, {old.get('dtype')}"
                if old.get("method") == method and old.get("dtype") == dtype:
                    what += ", other parameters"
                raise LpsError(
                    f"dataset {ds.name!r}: flow_{cam} was computed with {what}; pass --overwrite "
                    f"to recompute it with {method}, {dtype}"
                )

        tasks: list[FlowTask] = []
        reports = []
        for ds, cam in targets:
            done = flow_done(ds, cam) if _complete(ds, cam, record, overwrite) else _prepare(ds, cam, record, overwrite)
            rep = FlowTarget(ds.name, cam, episodes_total=ds.num_episodes, episodes_skipped=int(done.sum()))
            reports.append(rep)
            for e in np.flatnonzero(~done):
                start, stop = ds.episode_bounds(int(e))
                tasks.append(FlowTask(len(tasks), store_path, ds.name, cam, int(e), start, stop))
            log(f"{ds.name}/{cam}: {rep.episodes_skipped}/{rep.episodes_total} episodes already done")
        total = sum(t.stop - t.start for t in tasks)
        by_key = {(r.dataset, r.camera): r for r in reports}

        from tqdm import tqdm

        pending = {(t.dataset, t.camera) for t in tasks}
        handles = {
            (ds.name, cam): (ds.frame_writer(flow_key(cam)), ds.frame_writer(flow_done_key(cam), group="meta"))
            for ds, cam in targets
            if (ds.name, cam) in pending
        }
        bar = tqdm(total=total, unit="frame", desc=f"flow {method}", disable=not progress or not tasks, smoothing=0.1)
        try:
            for j, prepared in _run(tasks, method, params or {}, dtype, workers):
                t = tasks[j]
                rows, flags = handles[(t.dataset, t.camera)]
                rows.write(prepared, fresh=True)  # 1. the rows (of an episode not yet committed)
                flags[t.episode : t.episode + 1] = np.ones(1, bool)  # 2. the commit flag
                rep = by_key[(t.dataset, t.camera)]
                rep.episodes_computed += 1
                rep.frames_computed += t.stop - t.start
                bar.update(t.stop - t.start)
        finally:
            bar.close()
    return reports


def _complete(ds: Dataset, cam: str, record: dict[str, Any], overwrite: bool) -> bool:
    """Whether ``flow_<cam>`` is whole, with these settings and at this shape: then nothing is
    written to the dataset and its lock is not taken (another process may be appending to it, or
    checking it the same way)."""
    old = (ds.attrs.get("flow") or {}).get(cam)
    if overwrite or old is None or not _same_settings(old, record) or not ds.has(flow_key(cam)):
        return False
    a = ds.array(flow_key(cam))
    return _fits(ds, a, record) and a.shape[0] >= ds.num_frames and bool(flow_done(ds, cam).all())


def _fits(ds: Dataset, a: Any, record: dict[str, Any]) -> bool:
    """Whether a stored ``flow_<cam>`` array has the dataset's image size and ``record``'s dtype."""
    return a.shape[1:] == (*ds.spec.image_size, 2) and str(a.dtype) == record["dtype"]


def _prepare(ds: Dataset, cam: str, record: dict[str, Any], overwrite: bool) -> np.ndarray:
    """Create or grow ``flow_<cam>`` and ``meta/flow_done_<cam>``, record the settings; returns
    the done flags (E,)."""
    key, done_key = flow_key(cam), flow_done_key(cam)
    h, w = ds.spec.image_size
    old = (ds.attrs.get("flow") or {}).get(cam)
    stale = old is not None and not _same_settings(old, record)
    if overwrite or stale:  # stale without overwrite only when nothing was done (checked before)
        # the flags go first: a kill after this point leaves nothing counted as done
        ds.delete_array(done_key)
        ds.delete_array(key)
    if ds.has(key) and not _fits(ds, ds.array(key), record):
        ds.delete_array(done_key)
        ds.delete_array(key)
    a = ds.create_frame_array(key, (h, w, 2), record["dtype"])
    if a.shape[0] < ds.num_frames:  # the dataset grew since the last run
        ds.resize_array(key, ds.num_frames)
    flags = ds.create_episode_array(done_key, "bool", False)
    if flags.shape[0] < ds.num_episodes:
        ds.resize_array(done_key, ds.num_episodes, group="meta")
    flow = dict(ds.attrs.get("flow") or {})
    flow[cam] = record
    ds.set_attrs(flow=flow)
    return flow_done(ds, cam)


def _run(
    tasks: list[FlowTask], method: str, params: dict[str, Any], dtype: str, workers: int
) -> Iterable[tuple[int, Any]]:
    """Results in task order, at most a few episodes ahead of the writer (memory stays flat).

    One worker: a compute thread in this process, so that reading, encoding and the caller's writes run
    beside the OpenCV calls, which release the GIL; no transfer between processes. More: a spawn
    pool (fork is unsafe beside zarr's I/O thread) with a bounded window of tasks in flight."""
    if not tasks:
        return
    if workers == 1:
        yield from _run_thread(tasks, method, params, dtype)
        return
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers, initializer=_worker_init, initargs=(method, params, dtype, 1))
    try:
        pending: collections.deque = collections.deque()
        it = iter(tasks)
        for t in it:
            pending.append(pool.apply_async(_worker_episode, (t,)))
            if len(pending) >= 2 * workers:
                break
        while pending:
            yield pending.popleft().get()
            nxt = next(it, None)
            if nxt is not None:
                pending.append(pool.apply_async(_worker_episode, (nxt,)))
        pool.close()  # normal end: let the workers exit on their own
    except BaseException:  # an error, Ctrl-C, or the consumer stopped early
        pool.terminate()
        raise
    finally:
        pool.join()


_DONE = object()


def _run_thread(tasks: list[FlowTask], method: str, params: dict[str, Any], dtype: str) -> Iterable[tuple[int, Any]]:
    """One worker: a thread does nothing but the OpenCV calls (which release the GIL); this
    thread reads the episodes ahead, encodes the results and leaves the writing to the caller."""
    threads = cv2.getNumThreads()
    _worker_init(method, params, dtype, 1)
    inbox: queue.Queue = queue.Queue()
    outbox: queue.Queue = queue.Queue()
    stop = threading.Event()

    def compute() -> None:
        try:
            while not stop.is_set():
                item = inbox.get()
                if item is _DONE:
                    return
                job, frames = item
                outbox.put((job, episode_flow(frames, method, params)))
        except BaseException as e:  # handed to the consumer, raised there
            outbox.put(e)

    it = iter(tasks)
    by_job = {t.job: t for t in tasks}

    def feed() -> bool:
        t = next(it, None)
        if t is None:
            return False
        inbox.put((t.job, _read_frames(t)))
        return True

    th = threading.Thread(target=compute, name="lps-flow-compute", daemon=True)
    th.start()
    try:
        in_flight = sum(feed() for _ in range(2))  # one computing, one waiting: never idle
        while in_flight:
            item = outbox.get()
            if isinstance(item, BaseException):
                raise item
            in_flight -= 1
            in_flight += feed()
            job, flow = item
            yield job, _encoder(by_job[job]).prepare(by_job[job].start, encode_flow(flow, dtype))
    finally:
        stop.set()
        inbox.put(_DONE)
        th.join()
        cv2.setNumThreads(threads)
        _WORKER.clear()


# ---------------------------------------------------------------------------------- show
def episode_frames_and_flow(
    store_path: str | os.PathLike, dataset: str, episode: int, camera: str | None = None, method: str | None = None
) -> tuple[np.ndarray, np.ndarray, str]:
    """Frames ``(T, H, W, 3)`` uint8 and flow ``(T, H, W, 2)`` float32 of one episode, and where
    the flow came from. Stored flow is used when that episode has it and no other ``method`` is
    asked for; otherwise it is computed here (nothing is written)."""
    from lpsdata.store import Store

    with Store.open(store_path, mode="r") as s:
        ds = s[dataset]
        cams = ds.spec.cameras
        if not cams:
            raise LpsError(f"dataset {ds.name!r} has no images (no cameras): flow needs image_<camera> arrays")
        cam = camera if camera is not None else cams[0]
        if cam not in cams:
            raise LpsError(f"dataset {ds.name!r} has no camera {cam!r} (cameras: {', '.join(cams)})")
        if method is not None:
            resolve_method(method)
        start, stop = ds.episode_bounds(episode)
        frames = ds.read(image_key(cam), start, stop)
        attrs = (ds.attrs.get("flow") or {}).get(cam)
        stored = ds.has(flow_key(cam)) and attrs and flow_done(ds, cam)[episode % ds.num_episodes]
        if stored and (method is None or method == attrs["method"]):
            return frames, read_flow(ds, cam, start, stop), f"stored {attrs['method']}"
    m = method or DEFAULT_METHOD
    t0 = time.perf_counter()
    flow = episode_flow(frames, m)
    return frames, flow, f"computed {m} ({time.perf_counter() - t0:.2f} s, not stored)"
