"""Open X-Embodiment (RLDS datasets in the TFDS layout) -> one store dataset, without TensorFlow.

A TFDS dataset version directory holds ``dataset_info.json`` (splits, shard lengths, file
format), ``features.json`` (the feature spec) and the shards
(``<name>-<split>.tfrecord-XXXXX-of-YYYYY`` or ``.array_record-...``). Each record is one
serialized episode whose ``steps`` are the frames.

Pipeline, one episode in memory at a time:

1. :func:`open_tfds_dir` reads the metadata with ``tfds.builder_from_directory``;
2. :func:`iter_records` streams the shards record by record (CRC-checked framing,
   :mod:`lpsdata.sources.tfrecord`) and a :class:`Decoder` decodes each record with the
   features of ``features.json`` (the parser of ``features.deserialize_example_np``, column
   by column) and resizes the camera frames as it decodes them (unused image features are
   not decoded at all);
3. a per-dataset *standardization function* (:data:`LAYOUTS`, after Octo's) maps the
   dataset's own keys to the store: action, language, success;
4. :func:`ingest_oxe` applies the episode-length filters and appends the episodes in atomic
   batches from one writer thread while the next ones decode (re-running resumes: episodes are
   keyed by shard file + record index). Memory holds one batch (at most 1024 frames or 64 MB of
   images at store resolution) and two episodes, whatever the dataset's size.

Action convention (Octo's): 7 numbers ``[dx, dy, dz, droll, dpitch, dyaw, gripper]``,
end-effector deltas as the dataset defines them, and an *absolute* gripper in ``[0, 1]`` with
**1 = open, 0 = closed**. Datasets whose actions cannot be put in that form keep their raw
action (``action_space.kind = "raw"``, one name per dimension).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lpsdata.errors import LpsError
from lpsdata.imaging import resize_frames
from lpsdata.schema import ActionSpace, DatasetSpec, Episode, check_image_size, check_name
from lpsdata.sources.tfrecord import iter_shard

EEF_ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]
GRIPPER_CONVENTION = "absolute, 1 = open, 0 = closed"


# ---------------------------------------------------------------------------------- metadata
@dataclass
class Shard:
    path: Path
    num_records: int | None
    """Records the metadata promises (``None`` when ``dataset_info.json`` has no shard lengths)."""


@dataclass
class TfdsSource:
    """An opened TFDS dataset version directory."""

    path: Path
    name: str
    version: str
    description: str
    file_format: str
    split: str
    shards: list[Shard]
    features: Any
    """The top-level ``tfds.features.FeaturesDict``."""
    step_features: dict[str, Any]
    """Flat ``{"observation/image": feature, ...}`` of one step."""
    episode_features: dict[str, Any]
    """Flat episode-level features (``success``, ``episode_metadata/file_path``, ...)."""

    @property
    def num_episodes(self) -> int | None:
        counts = [s.num_records for s in self.shards]
        return None if any(c is None for c in counts) else int(sum(counts))

    def describe_keys(self) -> str:
        """One line listing every step key with its shape and dtype (for error messages)."""
        return ", ".join(f"{k} {_describe_feature(f)}" for k, f in sorted(self.step_features.items()))


def _describe_feature(feat: Any) -> str:
    import tensorflow_datasets as tfds  # noqa: PLC0415

    kind = "Image" if isinstance(feat, tfds.features.Image) else type(feat).__name__
    try:
        shape = tuple(feat.shape)
        dtype = np.dtype(feat.np_dtype).name
    except Exception:  # nested or exotic features have no single shape
        return kind
    return f"{kind}{list(shape)} {dtype}"


def _flatten_features(fd: Any, prefix: str = "") -> dict[str, Any]:
    import tensorflow_datasets as tfds  # noqa: PLC0415

    out: dict[str, Any] = {}
    for key in fd.keys():
        feat = fd[key]
        if isinstance(feat, tfds.features.FeaturesDict):
            out.update(_flatten_features(feat, f"{prefix}{key}/"))
        else:
            out[prefix + key] = feat
    return out


def _flatten_values(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flatten_values(value, f"{prefix}{key}/"))
        else:
            out[prefix + key] = value
    return out


def open_tfds_dir(path: str | Path, split: str = "train") -> TfdsSource:
    """Open a TFDS dataset *version* directory (``<name>/<version>/``) and check that it is an
    RLDS dataset whose shards are all on disk. Raises :class:`LpsError` naming what is wrong."""
    path = Path(path)
    if not path.exists():
        raise LpsError(f"{path}: no such directory")
    if not path.is_dir():
        raise LpsError(f"{path}: not a directory (expected a TFDS dataset version directory)")
    missing = [f for f in ("dataset_info.json", "features.json") if not (path / f).is_file()]
    if missing:
        hint = ""
        below = sorted(path.glob("*/dataset_info.json")) + sorted(path.glob("*/*/dataset_info.json"))
        if below:
            hint = f"; did you mean {below[0].parent}?"
        raise LpsError(
            f"{path}: not a TFDS dataset directory (no {' or '.join(missing)}; a TFDS dataset lives in "
            f"<name>/<version>/ with dataset_info.json, features.json and its shards){hint}"
        )
    import tensorflow_datasets as tfds  # noqa: PLC0415

    try:
        builder = tfds.builder_from_directory(str(path))
        info = builder.info
        features = info.features
    except Exception as e:  # tfds raises many types for malformed metadata
        raise LpsError(f"{path}: cannot read the TFDS metadata ({type(e).__name__}: {e})") from None
    if features is None or "steps" not in features.keys() or not isinstance(features["steps"], tfds.features.Dataset):
        have = [] if features is None else list(features.keys())
        raise LpsError(f"{path}: not an RLDS dataset (features.json has no 'steps' sequence; top-level keys: {have})")
    splits = {name: s for name, s in info.splits.items()}
    if split not in splits:
        raise LpsError(f"{path}: no split {split!r} in dataset_info.json (splits: {sorted(splits)})")
    file_format = info.file_format.value if info.file_format is not None else "tfrecord"
    shards = []
    for fi in splits[split].file_instructions:
        shard_path = Path(fi.filename)
        if not shard_path.is_file():
            raise LpsError(f"{shard_path}: shard listed in dataset_info.json is missing")
        shards.append(Shard(shard_path, int(fi.examples_in_shard) if fi.examples_in_shard is not None else None))
    if not shards:
        raise LpsError(f"{path}: split {split!r} has no shards in dataset_info.json")
    episode_level = {k: f for k, f in _flatten_features(features).items() if k != "steps"}
    return TfdsSource(
        path=path,
        name=info.name,
        version=str(info.version),
        description=info.description or "",
        file_format=file_format,
        split=split,
        shards=shards,
        features=features,
        step_features=_flatten_features(features["steps"].feature),
        episode_features=episode_level,
    )


# ---------------------------------------------------------------------------------- trajectories
class Trajectory:
    """One decoded episode, steps stacked in time: ``traj["action/world_vector"] -> (T, 3)``.

    Keys are the dataset's own, flattened with ``/``. Strings stay a list of ``bytes``.
    Asking for a key the dataset does not have raises :class:`LpsError` listing the keys
    it has: that is how an unexpected layout is reported.
    """

    def __init__(self, steps: dict[str, Any], episode: dict[str, Any], length: int, where: str):
        self.steps = steps
        self.episode = episode
        self.length = length
        self.where = where

    def has(self, key: str) -> bool:
        return key in self.steps

    def __getitem__(self, key: str) -> Any:
        if key not in self.steps:
            raise LpsError(f"{self.where}: the dataset has no step key {key!r}; available: {sorted(self.steps)}")
        return self.steps[key]

    def floats(self, key: str) -> np.ndarray:
        """A numeric step key as ``(T, D)`` float32 (scalars become ``D = 1``)."""
        arr = np.asarray(self[key])
        if arr.dtype.kind not in "biuf":
            raise LpsError(f"{self.where}: step key {key!r} is not numeric (dtype {arr.dtype})")
        return arr.reshape(self.length, -1).astype(np.float32)

    def text(self, key: str) -> str:
        """The episode's instruction from a per-step string key: the first non-empty one."""
        for value in self[key]:
            s = value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)
            if s.strip():
                return s.strip()
        return ""


@dataclass
class Standard:
    """What a standardization function returns for one trajectory."""

    action: np.ndarray
    """``(T, A)`` float32."""
    action_names: list[str]
    action_kind: str = "eef_delta"
    language: str = ""
    success: bool | None = None


# ---------------------------------------------------------------------------------- gripper helpers
def rel_to_abs_gripper(rel: np.ndarray, threshold: float = 0.1) -> np.ndarray:
    """Relative gripper commands (``+1`` close, ``-1`` open, ~0 no change) -> absolute state
    (1 open, 0 closed). Each command holds until the next one; before the first command the
    gripper is in the opposite state of that command (open when nothing is ever commanded)."""
    rel = np.asarray(rel, np.float32).reshape(-1)
    target = np.where(rel < -threshold, 1.0, np.where(rel > threshold, 0.0, np.nan))
    commanded = np.flatnonzero(~np.isnan(target))
    start = 1.0 - target[commanded[0]] if len(commanded) else 1.0
    out = np.empty_like(rel)
    state = start
    for t in range(len(rel)):
        if not np.isnan(target[t]):
            state = target[t]
        out[t] = state
    return out


def binarize_gripper(g: np.ndarray, low: float = 0.05, high: float = 0.95) -> np.ndarray:
    """Continuous absolute gripper (1 open, 0 closed) -> exactly 0/1. Values in between take the
    next clear value (the gripper is moving towards it); trailing ones are rounded."""
    g = np.asarray(g, np.float32).reshape(-1)
    out = np.empty_like(g)
    carry = float(g[-1] >= 0.5) if len(g) else 1.0
    for t in range(len(g) - 1, -1, -1):
        if g[t] > high:
            carry = 1.0
        elif g[t] < low:
            carry = 0.0
        out[t] = carry
    return out


def _eef(xyz: np.ndarray, rot: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    return np.concatenate([xyz, rot, gripper.reshape(-1, 1)], axis=1).astype(np.float32)


# ---------------------------------------------------------------------------------- standardization
# One small function per dataset, after Octo's oxe_standardization_transforms: the dataset's
# keys in, the store's action / language / success out.


def standardize_fractal(t: Trajectory) -> Standard:
    """RT-1 (``fractal20220817_data``): world_vector + rotation_delta, relative gripper command."""
    g = rel_to_abs_gripper(t.floats("action/gripper_closedness_action")[:, 0])
    return Standard(
        action=_eef(t.floats("action/world_vector"), t.floats("action/rotation_delta"), g),
        action_names=EEF_ACTION_NAMES,
        language=t.text("observation/natural_language_instruction"),
    )


def standardize_kuka(t: Trajectory) -> Standard:
    """QT-Opt (``kuka``): the RT-1 action layout; its instruction is the same uninformative
    sentence for every episode, so (as Octo does) none is kept; episode-level ``success``."""
    g = rel_to_abs_gripper(t.floats("action/gripper_closedness_action")[:, 0])
    success = t.episode.get("success")
    return Standard(
        action=_eef(t.floats("action/world_vector"), t.floats("action/rotation_delta"), g),
        action_names=EEF_ACTION_NAMES,
        language="",
        success=None if success is None else bool(success),
    )


def standardize_bridge(t: Trajectory) -> Standard:
    """BridgeData V2 (WidowX). Two layouts exist: the RLDS release (``bridge`` in the current
    TFDS catalog, ``bridge_dataset`` in Octo) with a 7-dim ``action`` whose last entry is an
    absolute gripper (1 open), and the first OXE copy with ``world_vector`` /
    ``rotation_delta`` / ``open_gripper``."""
    if t.has("action/world_vector"):
        return Standard(
            action=_eef(
                t.floats("action/world_vector"),
                t.floats("action/rotation_delta"),
                t.floats("action/open_gripper")[:, 0],
            ),
            action_names=EEF_ACTION_NAMES,
            language=t.text("observation/natural_language_instruction"),
        )
    a = t.floats("action")
    if a.shape[1] != 7:
        raise LpsError(f"{t.where}: bridge action has {a.shape[1]} dims, expected 7")
    return Standard(
        action=_eef(a[:, :3], a[:, 3:6], binarize_gripper(a[:, 6])),
        action_names=EEF_ACTION_NAMES,
        language=t.text("language_instruction"),
    )


def standardize_taco_play(t: Trajectory) -> Standard:
    """TACO-Play (Franka): ``rel_actions_world`` (xyz, euler deltas in the base frame); its last
    entry is -1 open / +1 close, mapped to 1 open / 0 closed."""
    a = t.floats("action/rel_actions_world")
    gripper = np.clip((1.0 - a[:, 6]) / 2.0, 0.0, 1.0)
    return Standard(
        action=_eef(a[:, :3], a[:, 3:6], gripper),
        action_names=EEF_ACTION_NAMES,
        language=t.text("observation/natural_language_instruction"),
    )


def decode_language_table_instruction(codes: np.ndarray) -> str:
    """language_table stores the instruction as ``(512,)`` int32 character codes, zero padded."""
    codes = np.asarray(codes).reshape(-1)
    end = np.flatnonzero(codes == 0)
    codes = codes[: end[0]] if len(end) else codes
    return "".join(chr(int(c)) for c in codes).strip()


def standardize_language_table(t: Trajectory) -> Standard:
    """Language-Table (xArm pushing): a 2-dim planar end-effector delta; no rotation, and the
    gripper is always open."""
    a = t.floats("action")
    zeros = np.zeros((t.length, 3), np.float32)
    return Standard(
        action=_eef(np.concatenate([a[:, :2], zeros[:, :1]], axis=1), zeros, np.ones(t.length, np.float32)),
        action_names=EEF_ACTION_NAMES,
        language=decode_language_table_instruction(np.asarray(t["observation/instruction"])[0]),
    )


@dataclass(frozen=True)
class Layout:
    """How one source dataset maps to a store dataset."""

    name: str
    embodiment: str
    fps: float
    cameras: dict[str, tuple[str, ...]]
    """Store camera -> candidate step keys of the dataset (the first one present is used)."""
    standardize: Callable[[Trajectory], Standard]
    aliases: tuple[str, ...] = ()
    generic: bool = False
    """Made by :func:`generic_layout` from command-line keys, not a dataset's own function."""


LAYOUTS: dict[str, Layout] = {
    layout.name: layout
    for layout in (
        Layout("fractal20220817_data", "google_robot", 3.0, {"primary": ("observation/image",)}, standardize_fractal, ("rt1",)),
        Layout("kuka", "kuka_iiwa", 10.0, {"primary": ("observation/image",)}, standardize_kuka),
        Layout(
            "bridge", "widowx", 5.0, {"primary": ("observation/image_0", "observation/image")},
            standardize_bridge, ("bridge_dataset", "bridge_data_v2"),
        ),
        Layout(
            "taco_play", "franka", 15.0,
            {"primary": ("observation/rgb_static",), "wrist": ("observation/rgb_gripper",)}, standardize_taco_play,
        ),
        Layout("language_table", "xarm", 10.0, {"primary": ("observation/rgb",)}, standardize_language_table),
    )
}


def find_layout(name: str) -> Layout | None:
    """The standardization for a TFDS dataset name or one of its aliases."""
    for layout in LAYOUTS.values():
        if name == layout.name or name in layout.aliases:
            return layout
    return None


def generic_layout(
    name: str, image_key: str, action_keys: list[str], wrist_key: str | None = None,
    language_key: str | None = None, fps: float = 10.0, embodiment: str = "unknown",
) -> Layout:
    """A layout for a dataset without a standardization function: the given image key(s), the
    given action keys concatenated and kept raw (``kind = "raw"``, names ``key[i]``)."""

    def standardize(t: Trajectory) -> Standard:
        parts, names = [], []
        for key in action_keys:
            arr = t.floats(key)
            parts.append(arr)
            names += [f"{key}[{i}]" for i in range(arr.shape[1])] if arr.shape[1] > 1 else [key]
        lang_key = language_key or next(
            (k for k in ("language_instruction", "observation/natural_language_instruction") if t.has(k)), None
        )
        return Standard(
            action=np.concatenate(parts, axis=1), action_names=names, action_kind="raw",
            language=t.text(lang_key) if lang_key else "",
        )

    cameras = {"primary": (image_key,)}
    if wrist_key:
        cameras["wrist"] = (wrist_key,)
    return Layout(name, embodiment, fps, cameras, standardize, generic=True)


def resolve_cameras(source: TfdsSource, layout: Layout) -> dict[str, str]:
    """Store camera -> the dataset's image key, checked against ``features.json``."""
    out = {}
    for cam, candidates in layout.cameras.items():
        key = next((k for k in candidates if k in source.step_features), None)
        if key is None:
            raise LpsError(
                f"{source.path}: dataset {source.name!r} has no image key {' or '.join(candidates)} for camera "
                f"{cam!r} ({layout.name} layout); step keys: {source.describe_keys()}"
            )
        feat = source.step_features[key]
        shape = tuple(getattr(feat, "shape", ()) or ())
        is_rgb8 = len(shape) == 3 and shape[-1] in (1, 3, 4) and np.dtype(feat.np_dtype) == np.uint8
        if not is_rgb8:
            raise LpsError(f"{source.path}: step key {key!r} is not an 8-bit image ({_describe_feature(feat)})")
        out[cam] = key
    return out


# ---------------------------------------------------------------------------------- decoding
@dataclass
class Decoder:
    """Decodes one serialized episode into a :class:`Trajectory`, camera frames resized to
    ``image_size`` as they are decoded (so memory holds the episode at store resolution).

    Image features are left encoded by the tfds decode: unused cameras are never decoded, and
    the used ones are decoded here by OpenCV (as tfds does) but, for JPEG, straight at the
    largest 1/2, 1/4 or 1/8 scale that keeps 1.5x the store size (libjpeg scales in the DCT
    domain, about twice as fast as a full decode followed by an area resize)."""

    source: TfdsSource
    cameras: dict[str, str]
    """Store camera -> step key of its image feature."""
    image_size: tuple[int, int]
    fast: bool = True
    """Decode whole step columns (see :meth:`decode`); ``False``: tfds' per-step decode only."""
    _decoders: dict[str, Any] = field(default_factory=dict)
    _jpeg_flag: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        import cv2  # noqa: PLC0415
        import tensorflow_datasets as tfds  # noqa: PLC0415

        skip: dict[str, Any] = {}
        for key, feat in self.source.step_features.items():
            if isinstance(feat, tfds.features.Image):
                node = skip
                *parents, leaf = key.split("/")
                for p in parents:
                    node = node.setdefault(p, {})
                node[leaf] = tfds.decode.SkipDecoding()
        self._decoders = {"steps": skip} if skip else {}
        h, w = self.image_size
        for cam, key in self.cameras.items():
            shape = tuple(self.source.step_features[key].shape)
            flag = cv2.IMREAD_COLOR
            for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4), (2, cv2.IMREAD_REDUCED_COLOR_2)):
                # keep 1.5x the store size after scaling: the area resize that follows then
                # does the final low-pass (a DCT-scaled image resized by ~1x aliases visibly)
                if shape[0] is not None and shape[1] is not None and shape[0] // factor >= 1.5 * h and shape[1] // factor >= 1.5 * w:
                    flag = reduced
                    break
            self._jpeg_flag[key] = flag

    def decode_image(self, key: str, value: Any, where: str) -> np.ndarray:
        """One camera frame (encoded bytes, or an array for a Tensor feature) -> ``(h, w, 3)`` RGB."""
        import cv2  # noqa: PLC0415

        if isinstance(value, (bytes, np.bytes_)):
            buf = np.frombuffer(value, np.uint8)
            is_jpeg = buf[:2].tobytes() == b"\xff\xd8"
            frame = cv2.imdecode(buf, self._jpeg_flag[key] if is_jpeg else cv2.IMREAD_COLOR)
            if frame is None:
                raise LpsError(f"{where}: step key {key!r}: the image bytes do not decode")
            frame = resize_frames(frame, self.image_size)
            return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        return resize_frames(_to_rgb(np.asarray(value)), self.image_size)

    def decode(self, record: bytes, where: str) -> Trajectory:
        """One serialized episode -> :class:`Trajectory`.

        The fast path parses the record with the same parser ``deserialize_example_np`` uses and
        takes every plain tensor as the whole ``(T, ...)`` column at once, calling a feature's
        own ``decode_example_np`` only for encoded values (zlib tensors); tfds' public path
        builds a nested dict per step, which costs more than the image decoding. Should the
        fast path fail on a record, the public path decodes it (and reports real errors), and
        is used from then on."""
        if not record:
            raise LpsError(f"{where}: empty record (0 bytes): not an episode")
        if self.fast:
            try:
                return self._decode_columns(record, where)
            except LpsError:
                raise
            except Exception:  # a tfds internals change: fall back for good
                self.fast = False
        return self._decode_steps(record, where)

    def _decode_columns(self, record: bytes, where: str) -> Trajectory:
        import tensorflow_datasets as tfds  # noqa: PLC0415

        parsed = self.source.features._example_parser_np.parse_example(record)
        flat = _flatten_values(parsed.pop("steps"))
        if set(flat) != set(self.source.step_features):
            raise ValueError("parsed step keys differ from features.json")
        T = len(next(iter(flat.values()))) if flat else 0
        image_keys = set(self.cameras.values())
        steps: dict[str, Any] = {}
        for key, value in flat.items():
            feat = self.source.step_features[key]
            if len(value) != T:
                raise ValueError(f"step key {key} has {len(value)} values, not {T}")
            kind = np.dtype(feat.np_dtype).kind
            if key in image_keys:
                frames = [self.decode_image(key, v, f"{where} step {i}") for i, v in enumerate(value)]
                steps[key] = np.stack(frames) if frames else np.zeros((0, *self.image_size, 3), np.uint8)
            elif isinstance(feat, tfds.features.Image) or kind in "OSU":
                steps[key] = list(value)  # strings, and the encoded bytes of unused cameras
            elif not isinstance(feat, tfds.features.Tensor):
                raise ValueError(f"step key {key}: no column decoding for {type(feat).__name__}")
            elif feat._encoded_to_bytes:  # zlib / bytes-encoded tensors: the feature decodes them
                steps[key] = np.stack([np.asarray(feat.decode_example_np(v)) for v in value])
            else:
                arr = np.asarray(value, dtype=feat.np_dtype)
                shape = tuple(feat.shape)
                steps[key] = arr.reshape((T, *shape)) if None not in shape else arr
        return Trajectory(steps, _flatten_values(parsed), T, where)

    def _decode_steps(self, record: bytes, where: str) -> Trajectory:
        try:
            example = self.source.features.deserialize_example_np(record, decoders=self._decoders or None)
        except Exception as e:  # protobuf / tfds errors on a record that does not match features.json
            raise LpsError(f"{where}: cannot decode the record with features.json ({type(e).__name__}: {e})") from None
        steps_ds = example.pop("steps", None)
        if steps_ds is None:
            raise LpsError(f"{where}: the record holds no 'steps' (not an RLDS episode)")
        T = len(steps_ds)
        image_keys = set(self.cameras.values())
        columns: dict[str, list[Any]] = {}
        for i in range(T):
            for key, value in _flatten_values(steps_ds[i]).items():
                if key in image_keys:
                    value = self.decode_image(key, value, f"{where} step {i}")
                columns.setdefault(key, []).append(value)
        steps: dict[str, Any] = {}
        for key, values in columns.items():
            if values and isinstance(values[0], (bytes, str)):
                steps[key] = values  # strings, and the encoded bytes of unused cameras
            else:
                steps[key] = np.stack([np.asarray(v) for v in values])
        return Trajectory(steps, _flatten_values(example), T, where)


def _to_rgb(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        frame = frame[..., None]
    if frame.shape[-1] == 1:
        return np.repeat(frame, 3, axis=-1)
    return frame[..., :3]


@dataclass
class RawEpisode:
    """One record of a shard, not yet decoded."""

    source_id: str
    shard: Path
    index: int
    record: bytes


def iter_records(source: TfdsSource, reader: str = "python") -> Iterator[RawEpisode]:
    """Every record of the split, shard by shard, with its source id. Checks that each shard
    holds as many records as ``dataset_info.json`` says (a short shard is a truncated one)."""
    for shard in source.shards:
        n = 0
        for index, record in iter_shard(shard.path, source.file_format, reader):
            n += 1
            yield RawEpisode(f"{source.name}/{source.split}/{shard.path.name}#{index}", shard.path, index, record)
        if shard.num_records is not None and n != shard.num_records:
            raise LpsError(
                f"{shard.path}: truncated shard: {n} records, dataset_info.json says {shard.num_records} "
                f"(record {n} is missing)"
            )


# ---------------------------------------------------------------------------------- ingest
@dataclass
class IngestReport:
    """What one ``ingest_oxe`` call did."""

    dataset: str
    source: str
    records: int = 0
    added: int = 0
    present: int = 0
    too_short: int = 0
    too_long: int = 0
    frames: int = 0
    seconds: float = 0.0
    decode_seconds: float = 0.0
    """Time spent reading, decoding and standardizing (main thread)."""
    write_seconds: float = 0.0
    """Time spent in ``append_episode`` (writer thread; overlaps decoding)."""

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0


def ingest_oxe(
    data_dir: str | Path,
    store_path: str | Path,
    dataset: str | None = None,
    *,
    split: str = "train",
    episodes: int | None = None,
    min_len: int = 1,
    max_len: int | None = None,
    image_size: int | tuple[int, int] = 84,
    standardize: str | None = None,
    image_key: str | None = None,
    wrist_key: str | None = None,
    action_keys: list[str] | None = None,
    language_key: str | None = None,
    fps: float | None = None,
    embodiment: str | None = None,
    camera_names: dict[str, str] | None = None,
    reader: str = "python",
    progress: bool = True,
    background_writes: bool = True,
) -> IngestReport:
    """Ingest one TFDS (RLDS) dataset version directory into ``store_path`` as dataset
    ``dataset`` (default: the TFDS name).

    ``episodes`` caps the episodes kept (those already in the store count, so a re-run with the
    same arguments resumes and ends with the same set); ``min_len`` / ``max_len`` filter by
    episode length. ``image_key`` / ``action_keys`` select the generic layout for a dataset
    without a standardization function (they also override a known one). ``camera_names``
    renames the store cameras (``{"primary": "agentview"}``), e.g. to share one camera name
    with the other datasets of a pretraining mixture. Everything about the
    source is checked before the store is touched; each episode is appended atomically.
    """
    from tqdm import tqdm  # noqa: PLC0415

    from lpsdata.store import Store  # noqa: PLC0415

    if min_len < 1:
        raise LpsError(f"--min-len must be >= 1, got {min_len}")
    if max_len is not None and max_len < min_len:
        raise LpsError(f"--max-len {max_len} is below --min-len {min_len}")
    if episodes is not None and episodes < 1:
        raise LpsError(f"--episodes must be >= 1, got {episodes}")
    size = check_image_size(image_size)

    source = open_tfds_dir(data_dir, split)
    if image_key or action_keys:
        if not (image_key and action_keys):
            raise LpsError("the generic layout needs both --image-key and --action-key")
        known = find_layout(standardize or source.name)
        layout = generic_layout(
            source.name, image_key, list(action_keys), wrist_key, language_key,
            fps=fps or (known.fps if known else 10.0),
            embodiment=embodiment or (known.embodiment if known else "unknown"),
        )
    else:
        layout = find_layout(standardize or source.name)
        if layout is None:
            raise LpsError(
                f"{source.path}: no standardization for dataset {standardize or source.name!r} "
                f"(known: {', '.join(sorted(LAYOUTS))}); pass --standardize NAME, or --image-key and "
                f"--action-key for the generic layout. Step keys: {source.describe_keys()}"
            )
    for k in action_keys or []:
        if k not in source.step_features:
            raise LpsError(f"{source.path}: --action-key {k!r} is not a step key; step keys: {source.describe_keys()}")
    if language_key and language_key not in source.step_features:
        raise LpsError(f"{source.path}: --language-key {language_key!r} is not a step key; step keys: {source.describe_keys()}")
    cameras = resolve_cameras(source, layout)
    decoder = Decoder(source, cameras, size)
    for cam, new in (camera_names or {}).items():
        if cam not in cameras:
            raise LpsError(f"cannot rename camera {cam!r}: the {layout.name} layout has cameras {sorted(cameras)}")
        check_name("camera", new)
    cameras = {(camera_names or {}).get(cam, cam): key for cam, key in cameras.items()}
    if len(cameras) != len(decoder.cameras):
        raise LpsError(f"camera names {camera_names} give two cameras the same name")
    name = dataset or (source.name if layout.generic or find_layout(source.name) is not layout else layout.name)

    provenance = {
        "tfds_name": source.name,
        "tfds_version": source.version,
        "data_dir": str(source.path.resolve()),
        "split": split,
        "file_format": source.file_format,
        "standardization": "generic" if layout.generic else layout.name,
        "image_keys": cameras,
        "gripper": GRIPPER_CONVENTION,
        "min_len": min_len,
        "max_len": max_len,
    }
    report = IngestReport(dataset=name, source=str(source.path))
    t0 = time.perf_counter()
    with Store.open(store_path, mode="a", create=True) as store:
        ds = store[name] if name in store else None
        appender: _Appender | None = None
        kept = 0
        bar = tqdm(total=episodes or source.num_episodes, unit="ep", desc=f"oxe {name}", disable=not progress)
        try:
            for raw in iter_records(source, reader):
                report.records += 1
                if ds is not None and ds.has_episode(raw.source_id):
                    report.present += 1
                    kept += 1
                    bar.update(1)
                    if episodes is not None and kept >= episodes:
                        break
                    continue
                where = f"{raw.shard}: record {raw.index}"
                t_decode = time.perf_counter()
                traj = decoder.decode(raw.record, where)
                raw.record = b""  # the encoded bytes are no longer needed
                if traj.length < min_len:
                    report.too_short += 1
                    continue
                if max_len is not None and traj.length > max_len:
                    report.too_long += 1
                    continue
                std = layout.standardize(traj)
                episode = _to_episode(raw, traj, std, cameras)
                report.decode_seconds += time.perf_counter() - t_decode
                if ds is None:
                    spec = DatasetSpec(
                        name=name, source="oxe", embodiment=layout.embodiment, task=source.description or source.name,
                        fps=float(layout.fps), cameras=list(cameras), image_size=size,
                        action_space=ActionSpace(std.action.shape[1], list(std.action_names), std.action_kind),
                        provenance=provenance,
                    )
                    episode.arrays(spec)  # validate the first episode before creating anything
                    ds = store.create_dataset(spec)
                    ds.source_ids  # noqa: B018  (loaded here, before the writer thread uses the dataset)
                if appender is None:
                    appender = _Appender(ds, report, background=background_writes)
                appender.put(episode)
                del episode, traj, std
                kept += 1
                bar.update(1)
                if episodes is not None and kept >= episodes:
                    break
        finally:
            bar.close()
            if appender is not None:
                appender.close()  # every queued episode is committed (or failed) before we return
        if appender is not None:
            appender.raise_error()
        if ds is not None and report.added:
            from lpsdata.stats import compute_stats  # noqa: PLC0415

            compute_stats(ds)  # normalization statistics, as every ingest leaves them
    report.seconds = time.perf_counter() - t0
    return report


class _Appender:
    """Appends episodes to one dataset from one background thread, so that decoding the next
    episode overlaps writing this one (OpenCV, blosc and file I/O release the GIL). It is still
    the only writer of the dataset. The queue holds one episode and a batch is bounded (see
    ``BATCH_FRAMES``), so memory stays bounded whatever the dataset's size."""

    def __init__(self, ds: Any, report: IngestReport, background: bool = True):
        self.ds = ds
        self.report = report
        self.error: BaseException | None = None
        self.background = background
        if background:
            self.queue: queue.Queue[Episode | None] = queue.Queue(maxsize=1)
            self.thread = threading.Thread(target=self._run, name="lps-oxe-writer", daemon=True)
            self.thread.start()

    BATCH_FRAMES = 1024
    BATCH_BYTES = 64 * 2**20
    """The writer commits episodes in batches of about this many frames, or of image bytes,
    whichever comes first (one array growth per batch instead of per episode: with 256 frames
    per batch the commits cost twice as much per frame; a kill loses at most the uncommitted
    batch, which a re-run ingests again)."""

    def _append(self, episodes: list[Episode]) -> None:
        t0 = time.perf_counter()
        new = {e.source_id: e.length for e in episodes if not self.ds.has_episode(e.source_id)}
        added = self.ds.append_episodes(episodes)
        self.report.write_seconds += time.perf_counter() - t0
        self.report.added += added
        self.report.present += len(episodes) - added
        self.report.frames += sum(new.values())

    def _run(self) -> None:
        pending: list[Episode] = []
        while True:
            episode = self.queue.get()
            if episode is not None and self.error is None:
                pending.append(episode)
            full = sum(e.length for e in pending) >= self.BATCH_FRAMES or (
                sum(im.nbytes for e in pending for im in e.images.values()) >= self.BATCH_BYTES
            )
            if pending and (episode is None or full):
                try:
                    self._append(pending)
                except BaseException as e:  # handed to the main thread by raise_error
                    self.error = e
                pending = []
            if episode is None:
                return

    def put(self, episode: Episode) -> None:
        self.raise_error()
        if self.background:
            self.queue.put(episode)
        else:
            self._append([episode])

    def raise_error(self) -> None:
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        if self.background:
            self.queue.put(None)
            self.thread.join()
            self.background = False


def _to_episode(raw: RawEpisode, t: Trajectory, std: Standard, cameras: dict[str, str]) -> Episode:
    T = t.length
    if std.action.shape[0] != T:
        raise LpsError(f"{t.where}: standardized action has {std.action.shape[0]} steps, the episode {T}")
    flags = {}
    for key in ("is_first", "is_last", "is_terminal"):
        flags[key] = np.asarray(t.steps[key], bool).reshape(T).copy() if t.has(key) else None
    # RLDS guarantees these; forcing them keeps an off-by-one source from failing validation.
    if flags["is_first"] is not None:
        flags["is_first"][0] = True
    if flags["is_last"] is not None:
        flags["is_last"][-1] = True
    reward = t.floats("reward")[:, 0] if t.has("reward") else None
    info: dict[str, Any] = {"shard": raw.shard.name, "record": raw.index}
    for key in ("episode_metadata/file_path", "episode_metadata/episode_id", "episode_id"):
        if key in t.episode:
            v = t.episode[key]
            info[key.split("/")[-1]] = v.decode("utf-8", "replace") if isinstance(v, bytes) else np.asarray(v).item()
    json.dumps(info, default=str)
    return Episode(
        source_id=raw.source_id,
        images={cam: t.steps[key] for cam, key in cameras.items()},
        action=std.action,
        reward=reward,
        is_first=flags["is_first"],
        is_last=flags["is_last"],
        is_terminal=flags["is_terminal"],
        success=std.success,
        language=std.language,
        info=info,
    )
