"""The store's vocabulary: format version, array names, and the two records every source
produces: a :class:`DatasetSpec` (what a homogeneous dataset is) and an :class:`Episode`
(one trajectory of it).

Array names inside ``datasets/<name>/data``:

============================  ===================  ======================================
name                          shape, dtype         meaning
============================  ===================  ======================================
``image_<camera>``            (N, H, W, 3) uint8   RGB, top-left origin, ``image_size``
``action``                    (N, A) float32       absent for action-free video
``reward``                    (N,) float32         zeros where the source has none
``is_first``                  (N,) bool            first frame of an episode
``is_last``                   (N,) bool            last frame of an episode
``is_terminal``               (N,) bool            episode ended by success/failure, not time
``proprio``                   (N, P) float32       optional robot state
``flow_<camera>``             (N, H, W, 2)         written by ``lps flow compute``
``<extra>``                   (N, ...) any         declared in ``DatasetSpec.extras``
============================  ===================  ======================================
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lpsdata.errors import LpsError

FORMAT_VERSION = 1

IMAGE_PREFIX = "image_"
FLOW_PREFIX = "flow_"
LOWDIM_KEYS = ("action", "reward", "proprio")
FLAG_KEYS = ("is_first", "is_last", "is_terminal")
ACTION_KINDS = ("eef_delta", "eef_pose", "joint_position", "joint_velocity", "twist", "raw")

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
MAX_NAME_LEN = 200
"""Longest dataset or camera name: names become file names (``<name>.lock``,
``flow_done_<camera>``), which most file systems cap at 255 bytes."""
RESERVED_DATASET_NAMES = ("index",)
"""Dataset names the store uses for itself (``.locks/index.lock`` serializes the index)."""
MAX_IMAGE_SIZE = 1024
"""Largest stored image side. An episode is held in memory at store resolution while it is
ingested: 1024 x 1024 x 3 is 3 MiB a frame, 3 GiB for 1,000 frames; beyond that a typo
(``--image-size 100000``: 30 GB a frame) would only fail deep inside OpenCV."""


def image_key(camera: str) -> str:
    return IMAGE_PREFIX + camera


def flow_key(camera: str) -> str:
    return FLOW_PREFIX + camera


def array_dir(store_path: str | Path, dataset: str, key: str, group: str = "data") -> Path:
    """Directory of one array of a store: ``<store>/datasets/<dataset>/<group>/<key>``."""
    return Path(store_path) / "datasets" / dataset / group / key


def check_name(kind: str, name: str) -> str:
    """Dataset and camera names become zarr paths and file names: keep them to a safe alphabet
    and length, and away from the names the store uses itself."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise LpsError(
            f"invalid {kind} name {name!r}: use letters, digits, '_', '-' and '.', "
            "starting with a letter or digit"
        )
    if len(name) > MAX_NAME_LEN:
        raise LpsError(f"invalid {kind} name {name[:40]}...: {len(name)} characters, at most {MAX_NAME_LEN}")
    if kind == "dataset" and name in RESERVED_DATASET_NAMES:
        raise LpsError(f"invalid dataset name {name!r}: reserved by the store, choose another name")
    return name


def check_image_size(size: int | tuple[int, int], what: str = "--image-size") -> tuple[int, int]:
    """``(H, W)`` from a side or a pair, each within ``1..MAX_IMAGE_SIZE``."""
    hw = (size, size) if isinstance(size, (int, np.integer)) else tuple(size)
    if len(hw) != 2 or not all(isinstance(v, (int, np.integer)) and 1 <= v <= MAX_IMAGE_SIZE for v in hw):
        raise LpsError(f"{what} {size}: each side must be an integer from 1 to {MAX_IMAGE_SIZE} pixels")
    return int(hw[0]), int(hw[1])


@dataclass
class ActionSpace:
    """What the numbers of ``data/action`` mean."""

    dim: int
    """Number of action dimensions ``A``."""
    names: list[str]
    """One name per dimension (``dx``, ``dy``, ..., ``gripper``)."""
    kind: str = "raw"
    """One of ``eef_delta``, ``eef_pose``, ``joint_position``, ``joint_velocity``, ``twist``, ``raw``."""

    def __post_init__(self) -> None:
        if len(self.names) != self.dim:
            raise LpsError(f"action space: {len(self.names)} names for dim {self.dim}")
        if self.kind not in ACTION_KINDS:
            raise LpsError(f"action space: unknown kind {self.kind!r}, expected one of {ACTION_KINDS}")

    def to_json(self) -> dict[str, Any]:
        return {"dim": self.dim, "names": list(self.names), "kind": self.kind}

    @classmethod
    def from_json(cls, d: dict[str, Any] | None) -> ActionSpace | None:
        return None if d is None else cls(dim=int(d["dim"]), names=list(d["names"]), kind=d["kind"])


@dataclass
class DatasetSpec:
    """A homogeneous dataset: one embodiment, one camera set, one resolution, one action space."""

    name: str
    """Group name under ``datasets/``."""
    source: str
    """Where the data came from: ``robosuite``, ``robomimic``, ``oxe``, ``rosbag``, ``video``, ..."""
    embodiment: str
    """Robot (``Panda``, ``IIWA``, ...) or ``human``."""
    task: str
    """Task name (``Lift``) or free text."""
    fps: float
    """Frame rate of the stored time axis."""
    cameras: list[str]
    """Camera names; each has an ``image_<camera>`` array."""
    image_size: tuple[int, int]
    """``(H, W)`` of every stored image."""
    action_space: ActionSpace | None = None
    """``None`` for action-free data (human video)."""
    proprio_dim: int = 0
    """Width of ``data/proprio``; 0 means no proprio array."""
    extras: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Extra per-frame arrays: ``{name: {"shape": [...], "dtype": "float64"}}`` (shape without N)."""
    provenance: dict[str, Any] = field(default_factory=dict)
    """Free JSON: source files, versions, settings used at ingest."""

    def __post_init__(self) -> None:
        check_name("dataset", self.name)
        for cam in self.cameras:
            check_name("camera", cam)
        self.image_size = check_image_size(tuple(int(v) for v in self.image_size), f"dataset {self.name!r}: image_size")
        if isinstance(self.action_space, dict):
            self.action_space = ActionSpace.from_json(self.action_space)
        for key in self.extras:
            check_name("extra array", key)
            if key in self.array_shapes_base():
                raise LpsError(f"extra array {key!r} collides with a standard array name")

    def array_shapes_base(self) -> dict[str, tuple[tuple[int, ...], str]]:
        h, w = self.image_size
        out: dict[str, tuple[tuple[int, ...], str]] = {}
        for cam in self.cameras:
            out[image_key(cam)] = ((h, w, 3), "uint8")
        if self.action_space is not None:
            out["action"] = ((self.action_space.dim,), "float32")
        out["reward"] = ((), "float32")
        for k in FLAG_KEYS:
            out[k] = ((), "bool")
        if self.proprio_dim:
            out["proprio"] = ((self.proprio_dim,), "float32")
        return out

    def array_shapes(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """Every per-frame array an episode must provide: ``{key: (shape without N, dtype)}``."""
        out = self.array_shapes_base()
        for key, d in self.extras.items():
            out[key] = (tuple(int(s) for s in d["shape"]), str(np.dtype(d["dtype"])))
        return out

    def to_attrs(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["image_size"] = list(self.image_size)
        d["action_space"] = None if self.action_space is None else self.action_space.to_json()
        json.dumps(d)  # fail here, not inside zarr, on a value that is not JSON
        return d

    @classmethod
    def from_attrs(cls, attrs: dict[str, Any]) -> DatasetSpec:
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in attrs.items() if k in names}
        kw["action_space"] = ActionSpace.from_json(attrs.get("action_space"))
        return cls(**kw)

    def compatible_with(self, other: DatasetSpec) -> list[str]:
        """Fields that differ in a way that changes array shapes or meaning."""
        diffs = []
        for f in ("source", "embodiment", "fps", "cameras", "image_size", "proprio_dim"):
            a, b = getattr(self, f), getattr(other, f)
            if (list(a) if isinstance(a, tuple) else a) != (list(b) if isinstance(b, tuple) else b):
                diffs.append(f"{f}: store has {a!r}, new data has {b!r}")
        if self.array_shapes() != other.array_shapes():
            diffs.append("array shapes/dtypes differ (action space or extras)")
        return diffs


@dataclass
class Episode:
    """One trajectory, as any source produces it, before it is appended to a store."""

    source_id: str
    """Stable id of this episode in its source (file + demo key, seed, ...): re-ingest is
    idempotent by it."""
    images: dict[str, np.ndarray]
    """``camera -> (T, H, W, 3) uint8``, already resized to the dataset's ``image_size``."""
    action: np.ndarray | None = None
    reward: np.ndarray | None = None
    is_first: np.ndarray | None = None
    is_last: np.ndarray | None = None
    is_terminal: np.ndarray | None = None
    proprio: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    success: bool | None = None
    language: str = ""
    seed: int | None = None
    info: dict[str, Any] = field(default_factory=dict)
    """Free JSON per episode (source file, time range, ...)."""
    aliases: tuple[str, ...] = ()
    """Source ids an older lps gave this same episode: an episode stored under one of them is
    not added again (re-running an ingest over an older store resumes)."""

    @property
    def length(self) -> int:
        for arr in self.images.values():
            return int(arr.shape[0])
        if self.action is not None:
            return int(self.action.shape[0])
        raise LpsError(f"episode {self.source_id!r} has neither images nor actions")

    def arrays(self, spec: DatasetSpec) -> dict[str, np.ndarray]:
        """The episode as ``{array name: array}`` with defaults filled in, validated against
        ``spec``. Raises :class:`LpsError` naming the first key that does not match."""
        T = self.length
        if T < 1:
            raise LpsError(f"episode {self.source_id!r} is empty")
        out: dict[str, np.ndarray] = {}
        for cam, arr in self.images.items():
            out[image_key(cam)] = arr
        if self.action is not None:
            out["action"] = self.action
        out["reward"] = np.zeros(T, np.float32) if self.reward is None else self.reward
        first = np.zeros(T, bool)
        first[0] = True
        last = np.zeros(T, bool)
        last[-1] = True
        out["is_first"] = first if self.is_first is None else self.is_first
        out["is_last"] = last if self.is_last is None else self.is_last
        out["is_terminal"] = np.zeros(T, bool) if self.is_terminal is None else self.is_terminal
        if self.proprio is not None:
            out["proprio"] = self.proprio
        out.update(self.extras)

        expected = spec.array_shapes()
        where = f"episode {self.source_id!r} for dataset {spec.name!r}"
        for key in out:
            if key not in expected:
                raise LpsError(f"{where}: key {key!r} is not in the dataset (expected {sorted(expected)})")
        for key, (shape, dtype) in expected.items():
            if key not in out:
                raise LpsError(f"{where}: missing key {key!r}")
            arr = np.asarray(out[key])
            if arr.shape != (T, *shape):
                raise LpsError(f"{where}: key {key!r} has shape {arr.shape}, expected {(T, *shape)}")
            if arr.dtype != np.dtype(dtype):
                if np.dtype(dtype) == np.float32 and np.issubdtype(arr.dtype, np.floating):
                    arr = arr.astype(np.float32)  # float64 from simulators: a safe, documented cast
                elif np.dtype(dtype) == bool and arr.dtype in (np.uint8, np.int8, np.int64, np.int32):
                    arr = arr.astype(bool)
                else:
                    raise LpsError(f"{where}: key {key!r} has dtype {arr.dtype}, expected {dtype}")
            if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
                raise LpsError(f"{where}: key {key!r} contains NaN or inf")
            out[key] = np.ascontiguousarray(arr)
        if not out["is_first"][0] or not out["is_last"][-1]:
            raise LpsError(f"{where}: is_first must be set on the first frame and is_last on the last")
        return out
