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
4. :func:`read_oxe` applies the episode-length filters, and the ingest driver
   (:mod:`lpsdata.sources.ingest`) appends the episodes in atomic batches from one writer thread
   while the next ones decode (re-running resumes: episodes are keyed by shard file + record
   index). Memory holds one batch (at most 1024 frames or 64 MB of images at store resolution)
   and two episodes, whatever the dataset's size.

Action convention (Octo's): 7 numbers ``[dx, dy, dz, droll, dpitch, dyaw, gripper]``,
end-effector deltas as the dataset defines them, and an *absolute* gripper in ``[0, 1]`` with
**1 = open, 0 = closed**. Datasets whose actions cannot be put in that form keep their raw
action (``action_space.kind = "raw"``, one name per dimension).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

# tensorflow_datasets (the metadata reader) is imported where it is used: it takes seconds to
# import, which only an OXE ingest should pay (lpsdata.sources.oxe is imported for its layouts too)
from lpsdata.errors import LpsError
from lpsdata.imaging import imdecode, jpeg_shrink, resize_frames
from lpsdata.schema import (
    ActionSpace,
    DatasetSpec,
    Episode,
    check_image_size,
    check_name,
)
from lpsdata.sources.ingest import IngestReport, Reading, ingest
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
    largest 1/2, 1/4 or 1/8 scale that :func:`lpsdata.imaging.jpeg_shrink` allows (libjpeg
    scales in the DCT domain, about twice as fast as a full decode followed by an area resize)."""

    source: TfdsSource
    cameras: dict[str, str]
    """Store camera -> step key of its image feature."""
    image_size: tuple[int, int]
    fast: bool = True
    """Decode whole step columns (see :meth:`decode`); ``False``: tfds' per-step decode only."""
    _decoders: dict[str, Any] = field(default_factory=dict)
    _shrink: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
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
        for key in self.cameras.values():
            shape = tuple(self.source.step_features[key].shape)
            known = shape[0] is not None and shape[1] is not None
            self._shrink[key] = jpeg_shrink(shape, self.image_size) if known else 1

    def decode_image(self, key: str, value: Any, where: str) -> np.ndarray:
        """One camera frame (encoded bytes, or an array for a Tensor feature) -> ``(h, w, 3)`` RGB."""
        if isinstance(value, (bytes, np.bytes_)):
            frame = imdecode(np.frombuffer(value, np.uint8), self._shrink[key])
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


# ---------------------------------------------------------------------------------- the reader
@dataclass
class OxeConfig:
    """How an RLDS dataset becomes a store dataset (the options of ``lps ingest oxe``)."""

    split: str = "train"
    episodes: int | None = None
    """Keep at most this many episodes (those already in the store count, so a re-run with the
    same arguments resumes and ends with the same set)."""
    min_len: int = 1
    """Episodes shorter than this many steps are dropped (and counted)."""
    max_len: int | None = None
    """Episodes longer than this many steps are dropped (and counted)."""
    image_size: int | tuple[int, int] = 84
    standardize: str | None = None
    """Use this dataset's standardization instead of the one the TFDS name selects."""
    image_key: str | None = None
    """Generic layout (with ``action_keys``): step key of the primary camera."""
    wrist_key: str | None = None
    action_keys: list[str] | None = None
    """Generic layout: step keys of the action, concatenated in order, kept raw."""
    language_key: str | None = None
    fps: float | None = None
    """Generic layout: the dataset's frame rate (default: the known layout's, else 10)."""
    embodiment: str | None = None
    camera_names: dict[str, str] | None = None
    """Renames of the store cameras (``{"primary": "agentview"}``)."""
    reader: str = "python"
    """Shard reader: ``python`` or ``tensorflow``."""

    def __post_init__(self) -> None:
        if self.min_len < 1:
            raise LpsError(f"--min-len must be >= 1, got {self.min_len}")
        if self.max_len is not None and self.max_len < self.min_len:
            raise LpsError(f"--max-len {self.max_len} is below --min-len {self.min_len}")
        if self.episodes is not None and self.episodes < 1:
            raise LpsError(f"--episodes must be >= 1, got {self.episodes}")


@dataclass
class OxeSource:
    """An RLDS dataset checked against a config, ready to stream: what :func:`open_oxe` gives."""

    source: TfdsSource
    layout: Layout
    cameras: dict[str, str]
    """Store camera -> the dataset's image key."""
    decoder: Decoder
    name: str
    """The store dataset's name."""
    cfg: OxeConfig


def open_oxe(data_dir: str | Path, cfg: OxeConfig, dataset: str | None = None) -> OxeSource:
    """Open a TFDS dataset version directory and check everything about it against ``cfg``
    (layout, keys, cameras) before anything is decoded or written. ``dataset``: the store
    dataset's name (default: the TFDS name, or the layout's for an alias)."""
    size = check_image_size(cfg.image_size)
    source = open_tfds_dir(data_dir, cfg.split)
    if cfg.image_key or cfg.action_keys:
        if not (cfg.image_key and cfg.action_keys):
            raise LpsError("the generic layout needs both --image-key and --action-key")
        known = find_layout(cfg.standardize or source.name)
        layout = generic_layout(
            source.name, cfg.image_key, list(cfg.action_keys), cfg.wrist_key, cfg.language_key,
            fps=cfg.fps or (known.fps if known else 10.0),
            embodiment=cfg.embodiment or (known.embodiment if known else "unknown"),
        )
    else:
        layout = find_layout(cfg.standardize or source.name)
        if layout is None:
            raise LpsError(
                f"{source.path}: no standardization for dataset {cfg.standardize or source.name!r} "
                f"(known: {', '.join(sorted(LAYOUTS))}); pass --standardize NAME, or --image-key and "
                f"--action-key for the generic layout. Step keys: {source.describe_keys()}"
            )
    for k in cfg.action_keys or []:
        if k not in source.step_features:
            raise LpsError(f"{source.path}: --action-key {k!r} is not a step key; step keys: {source.describe_keys()}")
    if cfg.language_key and cfg.language_key not in source.step_features:
        raise LpsError(f"{source.path}: --language-key {cfg.language_key!r} is not a step key; step keys: {source.describe_keys()}")
    cameras = resolve_cameras(source, layout)
    decoder = Decoder(source, cameras, size)
    renames = cfg.camera_names or {}
    for cam, new in renames.items():
        if cam not in cameras:
            raise LpsError(f"cannot rename camera {cam!r}: the {layout.name} layout has cameras {sorted(cameras)}")
        check_name("camera", new)
    cameras = {renames.get(cam, cam): key for cam, key in cameras.items()}
    if len(cameras) != len(decoder.cameras):
        raise LpsError(f"camera names {cfg.camera_names} give two cameras the same name")
    name = dataset or (source.name if layout.generic or find_layout(source.name) is not layout else layout.name)
    return OxeSource(source, layout, cameras, decoder, name, cfg)


def read_oxe(oxe: OxeSource, stored: frozenset[str] = frozenset()) -> Reading:
    """The reader of an RLDS dataset: streams its records (one in memory at a time), skipping
    those in ``stored`` without decoding them, decoding, filtering by length and standardizing
    the others. The spec is known once the first episode is standardized (its action width)."""
    cfg, source, layout = oxe.cfg, oxe.source, oxe.layout
    provenance = {
        "tfds_name": source.name,
        "tfds_version": source.version,
        "data_dir": str(source.path.resolve()),
        "split": cfg.split,
        "file_format": source.file_format,
        "standardization": "generic" if layout.generic else layout.name,
        "image_keys": oxe.cameras,
        "gripper": GRIPPER_CONVENTION,
        "min_len": cfg.min_len,
        "max_len": cfg.max_len,
    }
    reading = Reading(spec=None, episodes=())
    short, long = f"shorter than {cfg.min_len} steps", f"longer than {cfg.max_len} steps"

    def episodes() -> Iterator[Episode | str]:
        kept = 0
        for raw in iter_records(source, cfg.reader):
            if raw.source_id in stored:
                kept += 1
                yield raw.source_id
            else:
                traj = oxe.decoder.decode(raw.record, f"{raw.shard}: record {raw.index}")
                raw.record = b""  # the encoded bytes are no longer needed
                reading.decoded += traj.length
                if traj.length < cfg.min_len or (cfg.max_len is not None and traj.length > cfg.max_len):
                    why = short if traj.length < cfg.min_len else long
                    reading.dropped[why] = reading.dropped.get(why, 0) + 1
                    continue
                std = layout.standardize(traj)
                episode = _to_episode(raw, traj, std, oxe.cameras)
                if reading.spec is None:
                    reading.spec = DatasetSpec(
                        name=oxe.name, source="oxe", embodiment=layout.embodiment,
                        task=source.description or source.name, fps=float(layout.fps), cameras=list(oxe.cameras),
                        image_size=oxe.decoder.image_size,
                        action_space=ActionSpace(std.action.shape[1], list(std.action_names), std.action_kind),
                        provenance=provenance,
                    )
                del traj, std
                kept += 1
                yield episode
                del episode
            if cfg.episodes is not None and kept >= cfg.episodes:
                return

    reading.episodes = episodes()
    return reading


def ingest_oxe(
    data_dir: str | Path,
    store_path: str | Path,
    dataset: str | None = None,
    *,
    progress: bool = True,
    background_writes: bool = True,
    **options: Any,
) -> IngestReport:
    """Ingest one TFDS (RLDS) dataset version directory into ``store_path`` as dataset
    ``dataset`` (default: the TFDS name). ``options`` are :class:`OxeConfig`'s fields.

    ``image_key`` / ``action_keys`` select the generic layout for a dataset without a
    standardization function (they also override a known one); ``camera_names`` renames the
    store cameras, e.g. to share one camera name with the other datasets of a pretraining
    mixture. Everything about the source is checked before the store is touched; episodes are
    appended in atomic batches (:func:`lpsdata.sources.ingest.ingest`; ``background_writes``:
    from a writer thread) and a re-run resumes (episodes are keyed by shard file + record
    index)."""
    cfg = OxeConfig(**options)
    oxe = open_oxe(data_dir, cfg, dataset)
    return ingest(
        store_path, oxe.name, [oxe.source.path], lambda _, stored: read_oxe(oxe, stored), unit="dataset",
        progress=progress, episode_bar=True, total=cfg.episodes or oxe.source.num_episodes, background=background_writes,
    )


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
