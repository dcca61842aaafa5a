"""The lps store (format 1): one Zarr v3 group, one sub-group per dataset, time concatenated,
episodes delimited by ``meta/episode_ends``.

Write protocol (what makes a crash at any moment leave a valid store):

1. every per-frame array under ``data/`` is grown and written;
2. the per-episode arrays under ``meta/`` (except ``episode_ends``) are grown and written;
3. ``meta/episode_ends`` is extended by one value: **the commit record**. Its committed part
   is the longest strictly increasing positive prefix (see :func:`committed_ends`), so even a
   kill between growing it and writing the value commits nothing. Its chunks are written in
   order, so the uncommitted part is always fill (zeros): any other value there, an end past
   the arrays' length, or an end whose frame is not flagged ``is_last`` is damage, refused
   with a message naming ``lps doctor --store STORE --repair`` (never "repaired" by truncating).

Zarr's local store writes each chunk file atomically (temp file + rename), so a kill leaves
every array with whole chunks, some of them longer than ``episode_ends`` says. Opening a store
for writing truncates such rows (a torn write); readers never look past ``episode_ends``.

``index.parquet`` is derived data (one row per episode over all datasets), rewritten after each
append and rebuilt on open when it is out of step.

Every change to a store goes through this module (:class:`Dataset`: append, derived arrays
such as flow, attributes, repairs) and the chunk writer of :mod:`lpsdata.chunks`; the other
modules only ask for them, so the dataset's writer lock and the write order live here.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import zarr
from zarr.codecs import BloscCodec

from lpsdata.chunks import FrameWriter, frame_reader, frame_writer
from lpsdata.errors import LpsError
from lpsdata.schema import FLOW_PREFIX, FORMAT_VERSION, IMAGE_PREFIX, DatasetSpec, Episode

# Chunking, chosen for random 16-frame windows (benchmarks/loader_vs_hdf5.py measures it):
# a window touches at most two image chunks, and low-dim arrays are read whole into memory.
FRAME_CHUNK = 16
LOWDIM_CHUNK = 4096
META_CHUNK = 1024


def frame_codec() -> BloscCodec:
    """Codec for image and flow arrays: blosc-lz4. Rendered and camera frames compress 1.1-3x
    with it and it decodes faster than reading the raw bytes from disk (see the benchmark)."""
    return BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")


def lowdim_codec() -> BloscCodec:
    return BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")


META_ARRAYS: dict[str, Any] = {
    # name -> (dtype, fill) of per-episode arrays; strings use zarr's variable-length str.
    "success": ("int8", -1),  # 1 success, 0 failure, -1 unknown
    "seed": ("int64", -1),  # -1: no seed
    "source_id": (str, ""),
    "language": (str, ""),
    "info": (str, "{}"),  # JSON per episode
}

INDEX_FILE = "index.parquet"


def is_frame_key(key: str) -> bool:
    return key.startswith(IMAGE_PREFIX) or key.startswith(FLOW_PREFIX)


class Dataset:
    """One dataset group of a store. Created by :class:`Store`; not instantiated directly."""

    def __init__(self, store: Store, name: str, group: zarr.Group):
        self.store = store
        self.name = name
        self.group = group
        try:
            self._handles = (dict(group["data"].arrays()), dict(group["meta"].arrays()))
        except Exception as e:  # a damaged zarr.json: zarr says neither which nor where
            raise LpsError(f"{store.path}: dataset {name!r}: {_damaged_metadata(store.path / 'datasets' / name, e)}") from None
        self.spec = DatasetSpec.from_attrs(dict(group.attrs))
        self._ends: np.ndarray | None = None
        self._source_ids: set[str] | None = None

    # ------------------------------------------------------------------ reading
    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    @property
    def episode_ends(self) -> np.ndarray:
        """The committed episode ends; :class:`LpsError` when the commit record is damaged."""
        if self._ends is None:
            raw = np.asarray(self.group["meta/episode_ends"][:], dtype=np.int64)
            problem = ends_problem(raw, self._data_length(), self._flag)
            if problem:
                raise LpsError(
                    f"{self.store.path}: dataset {self.name!r}: meta/episode_ends is damaged ({problem}); "
                    f"nothing was changed: run `lps doctor --store {self.store.path} --repair`"
                )
            self._ends = committed_ends(raw)
        return self._ends

    def _data_length(self) -> int:
        """Rows every per-frame array of the spec holds (they are grown before the commit
        record; derived arrays such as flow are grown later, by their own stage)."""
        data = self.group["data"]
        return min((data[k].shape[0] for k in self.spec.array_shapes() if k in data), default=0)

    def _flag(self, key: str, rows: np.ndarray) -> np.ndarray:
        return np.asarray(self.group["data"][key][:], bool)[rows]

    @property
    def num_episodes(self) -> int:
        return int(len(self.episode_ends))

    @property
    def num_frames(self) -> int:
        ends = self.episode_ends
        return int(ends[-1]) if len(ends) else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    def episode_bounds(self, i: int) -> tuple[int, int]:
        n = self.num_episodes
        if not -n <= i < n:
            raise LpsError(f"dataset {self.name!r} has {n} episodes; episode {i} does not exist")
        i = i % n
        start = int(self.episode_ends[i - 1]) if i > 0 else 0
        return start, int(self.episode_ends[i])

    @property
    def keys(self) -> list[str]:
        """Names of the per-frame arrays under ``data/``."""
        return sorted(k for k, _ in self.group["data"].arrays())

    def has(self, key: str) -> bool:
        return key in self.group["data"]

    def array(self, key: str) -> zarr.Array:
        if key not in self.group["data"]:
            raise LpsError(f"dataset {self.name!r} has no array {key!r} (it has {self.keys})")
        return self.group["data"][key]

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames ``[start, stop)`` of one array (``stop`` defaults to the committed length).
        A missing or undecodable chunk is an :class:`LpsError` naming its file."""
        stop = self.num_frames if stop is None else stop
        self.array(key)  # the error naming the dataset's arrays
        rows = frame_reader(self.store.path, self.name, key)[start:stop]
        return rows if rows.flags.writeable else rows.copy()  # a view of a cached chunk: not the caller's to change

    def episode(self, i: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        start, stop = self.episode_bounds(i)
        keys = self.spec.array_shapes().keys() if keys is None else keys
        return {k: self.read(k, start, stop) for k in keys}

    def meta(self, key: str) -> np.ndarray:
        """A per-episode array (``success``, ``seed``, ``source_id``, ``language``, ``info``, ...)."""
        if key not in self.group["meta"]:
            raise LpsError(f"dataset {self.name!r} has no per-episode array meta/{key}")
        return self.group["meta"][key][: self.num_episodes]

    def episode_meta(self, i: int) -> dict[str, Any]:
        self.episode_bounds(i)  # range check
        g = self.group["meta"]
        success = int(g["success"][i])
        seed = int(g["seed"][i])
        return {
            "source_id": str(g["source_id"][i]),
            "success": None if success < 0 else bool(success),
            "seed": None if seed < 0 else seed,
            "language": str(g["language"][i]),
            "info": json.loads(str(g["info"][i]) or "{}"),
        }

    @property
    def source_ids(self) -> set[str]:
        if self._source_ids is None:
            n = self.num_episodes
            self._source_ids = set(map(str, self.group["meta/source_id"][:n])) if n else set()
        return self._source_ids

    def has_episode(self, source_id: str) -> bool:
        return source_id in self.source_ids

    def nbytes_on_disk(self, key: str | None = None) -> int:
        root = Path(self.store.path) / "datasets" / self.name
        root = root / "data" / key if key else root
        return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())

    # ------------------------------------------------------------------ writing
    def _require_writable(self) -> None:
        self.store._lock_dataset(self.name)

    def set_attrs(self, **values: Any) -> None:
        """Update dataset attributes (stats, flow settings, ...); values must be JSON."""
        self._require_writable()
        json.dumps(values)
        self.group.attrs.update(values)

    def create_frame_array(self, key: str, shape_tail: tuple[int, ...], dtype: str, length: int | None = None) -> zarr.Array:
        """Create (or return) a per-frame array with the store's chunking; used by writers of
        derived arrays such as flow. Its length starts at ``length`` (default: committed frames)."""
        self._require_writable()
        data = self.group["data"]
        if key in data:
            return data[key]
        n = self.num_frames if length is None else length
        return _create_frame_array(data, key, (n, *shape_tail), dtype)

    def create_episode_array(self, key: str, dtype: str, fill: Any) -> zarr.Array:
        """Create (or return) a per-episode array ``meta/<key>`` of ``num_episodes`` entries of
        ``fill``, chunked like the store's own per-episode arrays (e.g. flow's ``flow_done_<camera>``)."""
        self._require_writable()
        meta = self.group["meta"]
        if key in meta:
            return meta[key]
        return meta.create_array(key, shape=(self.num_episodes,), dtype=dtype, chunks=(META_CHUNK,), fill_value=fill)

    def resize_array(self, key: str, length: int, group: str = "data") -> None:
        """Set the length (first axis) of ``<group>/<key>``; rows past a shrunk length are dropped,
        grown rows read as the fill value until they are written."""
        self._require_writable()
        a = self._existing(key, group)
        if a.shape[0] != length:
            a.resize((length, *a.shape[1:]))

    def frame_writer(self, key: str, group: str = "data") -> FrameWriter:
        """The writer of ``<group>/<key>`` for this process, the dataset's one writer (it takes the
        lock): it writes whole chunk files (:class:`lpsdata.chunks.FrameWriter` says when each is
        renamed into place)."""
        self._require_writable()
        self._existing(key, group)
        return frame_writer(self.store.path, self.name, key, group)

    def _existing(self, key: str, group: str) -> zarr.Array:
        if group not in ("data", "meta") or key not in self.group[group]:
            raise LpsError(f"{self.store.path}: dataset {self.name!r} has no array {group}/{key}")
        return self.group[group][key]

    def delete_array(self, key: str) -> None:
        """Delete ``data/<key>`` or, when there is none, ``meta/<key>`` (nothing when neither exists)."""
        self._require_writable()
        if key in self.group["data"]:
            del self.group["data"][key]
        elif key in self.group["meta"]:
            del self.group["meta"][key]

    def append_episode(self, episode: Episode) -> bool:
        """Append one episode atomically. Returns False (and writes nothing) when an episode with
        the same ``source_id`` is already committed; raises :class:`LpsError` naming the key when
        the episode does not match the dataset."""
        return self.append_episodes([episode]) == 1

    def append_episodes(self, episodes: list[Episode]) -> int:
        """Append several episodes in one commit (each array grown once: much cheaper per frame
        for short episodes). All or nothing: a kill commits none of them. Episodes whose
        ``source_id`` is already stored (or repeated in the batch) are skipped; returns how many
        were appended."""
        self._require_writable()
        todo, seen = [], set()
        for ep in episodes:
            if not ep.source_id:
                raise LpsError(f"dataset {self.name!r}: an episode needs a source_id")
            if ep.source_id in seen or any(self.has_episode(s) for s in (ep.source_id, *ep.aliases)):
                continue
            seen.add(ep.source_id)
            todo.append((ep, ep.arrays(self.spec)))  # validate everything before writing anything
        if not todo:
            return 0
        try:
            return self._append(todo)
        except OSError as e:
            if e.errno not in _NO_SPACE:
                raise
            _remove_temporaries(Path(self.store.path) / "datasets" / self.name)
            where = f" ({e.filename})" if e.filename else ""
            raise LpsError(
                f"{self.store.path}: {os.strerror(e.errno)} while appending to dataset {self.name!r}{where}; "
                "the store keeps its last commit: free space and re-run to resume"
            ) from None

    def _append(self, todo: list[tuple[Episode, dict[str, np.ndarray]]]) -> int:
        n0, e0 = self.num_frames, self.num_episodes
        lengths = [ep.length for ep, _ in todo]
        n1, e1 = n0 + sum(lengths), e0 + len(todo)
        data, mg = self._arrays()
        for key in todo[0][1]:
            a = data[key]
            block = todo[0][1][key] if len(todo) == 1 else np.concatenate([arrs[key] for _, arrs in todo])
            if a.shape[0] != n0:  # defensive: the store was repaired on open
                a.resize((n0, *a.shape[1:]))
            a.resize((n1, *a.shape[1:]))
            # rows past the commit record: the chunk shared with committed rows is rewritten
            # whole and renamed into place; the others hold no committed row (lpsdata/chunks.py)
            w = frame_writer(self.store.path, self.name, key)
            w.write(w.prepare(n0, block), fresh=True)
        rows = [self._meta_values(ep) for ep, _ in todo]
        for key in META_ARRAYS:
            a = mg[key]
            a.resize((e1,))
            vals = [r[key] for r in rows]
            a[e0:e1] = np.array(vals, dtype=object if isinstance(vals[0], str) else a.dtype)
        new_ends = n0 + np.cumsum(lengths, dtype=np.int64)
        ends = mg["episode_ends"]
        ends.resize((e1,))
        for lo in [e0, *range((e0 // META_CHUNK + 1) * META_CHUNK, e1, META_CHUNK)]:
            hi = min(e1, (lo // META_CHUNK + 1) * META_CHUNK)
            ends[lo:hi] = new_ends[lo - e0 : hi - e0]  # commit, chunk by chunk in order: the rest stays fill
        self._ends = np.concatenate([self.episode_ends, new_ends])
        new_rows = []
        for i, (ep, _) in enumerate(todo):
            self.source_ids.add(ep.source_id)
            start = int(new_ends[i] - lengths[i])
            new_rows.append(self._row(e0 + i, start, lengths[i], rows[i]))
        self.store._on_append(self, e0, new_rows)
        self.store._write_index()
        return len(todo)

    def _arrays(self) -> tuple[dict[str, zarr.Array], dict[str, zarr.Array]]:
        """Handles of the data and meta arrays (group lookups are not free in zarr)."""
        if getattr(self, "_handles", None) is None:
            self._handles = (dict(self.group["data"].arrays()), dict(self.group["meta"].arrays()))
        data, meta = self._handles
        if set(data) != set(self.group["data"].array_keys()):  # arrays added (e.g. flow)
            self._handles = None
            return self._arrays()
        return data, meta

    @staticmethod
    def _meta_values(ep: Episode) -> dict[str, Any]:
        return {
            "success": -1 if ep.success is None else int(bool(ep.success)),
            "seed": -1 if ep.seed is None else int(ep.seed),
            "source_id": ep.source_id,
            "language": ep.language or "",
            "info": json.dumps(ep.info, default=_json_default),
        }

    def repair(self) -> list[str]:
        """Truncate rows past the commit record; returns what was truncated."""
        fixed = []
        n, e = self.num_frames, self.num_episodes
        for key, a in self.group["data"].arrays():
            if a.shape[0] > n:
                fixed.append(f"{self.name}/data/{key}: {a.shape[0]} -> {n}")
                a.resize((n, *a.shape[1:]))
        for key, a in self.group["meta"].arrays():
            if a.shape[0] > e:
                fixed.append(f"{self.name}/meta/{key}: {a.shape[0]} -> {e}")
                a.resize((e, *a.shape[1:]))
        return fixed

    def rebuild_episode_ends(self) -> str | None:
        """Rewrite a damaged ``meta/episode_ends`` from the ``is_first``/``is_last`` flags (each
        episode ends at a frame flagged ``is_last`` followed by one flagged ``is_first``), as many
        entries as the record held. Returns what changed, or None (nothing written) when the flags
        do not give that many episodes or their source ids are not written (``lps doctor --repair``)."""
        self._require_writable()
        raw = np.asarray(self.group["meta/episode_ends"][:], np.int64)
        written = int(np.flatnonzero(raw)[-1]) + 1 if raw.any() else 0
        n = self._data_length()
        data = self.group["data"]
        is_first = np.asarray(data["is_first"][:n], bool)
        is_last = np.asarray(data["is_last"][:n], bool)
        boundary = is_last & np.concatenate([is_first[1:], [True]])
        cand = np.flatnonzero(boundary).astype(np.int64) + 1
        if written == 0 or len(cand) < written or not is_first[0]:
            return None
        new = cand[:written]
        sids = self.group["meta/source_id"][:written]
        if len(sids) < written or not all(str(s) for s in sids):
            return None
        changed = [f"episode_ends[{i}]: {int(raw[i])} -> {int(new[i])}" for i in np.flatnonzero(raw[:written] != new)]
        self.group["meta/episode_ends"][:written] = new
        self._ends = None
        return "rebuilt from the is_first/is_last flags: " + ", ".join(changed)

    def index_rows(self) -> list[dict[str, Any]]:
        """The index rows of every committed episode, from one read of each per-episode array."""
        n = self.num_episodes
        if not n:
            return []
        ends = self.episode_ends
        starts = np.concatenate([[0], ends[:-1]])
        g = self.group["meta"]
        cols = {k: g[k][:n] for k in ("success", "seed", "source_id", "language")}
        return [
            self._row(i, int(starts[i]), int(ends[i] - starts[i]), {
                "success": int(cols["success"][i]), "seed": int(cols["seed"][i]),
                "source_id": str(cols["source_id"][i]), "language": str(cols["language"][i]),
            })
            for i in range(n)
        ]

    def _row(self, i: int, start: int, length: int, m: dict[str, Any]) -> dict[str, Any]:
        return {
            "dataset": self.name,
            "episode": i,
            "start": start,
            "length": length,
            "source_id": m["source_id"],
            "success": None if m["success"] < 0 else bool(m["success"]),
            "seed": None if m["seed"] < 0 else m["seed"],
            "language": m["language"],
            "embodiment": self.spec.embodiment,
            "task": self.spec.task,
            "source": self.spec.source,
        }


def committed_ends(raw: np.ndarray) -> np.ndarray:
    """The committed prefix of ``meta/episode_ends``.

    Growing the array (its metadata) and writing the new value (its chunk) are two atomic
    file writes; a kill between them leaves a trailing fill value (0). Episodes are never
    empty, so committed ends are strictly increasing and positive: the commit record is the
    longest such prefix. (:func:`ends_problem` tells a torn write from damage.)"""
    if len(raw) == 0:
        return raw
    ok = np.concatenate([[raw[0] > 0], np.diff(raw) > 0])
    n = len(raw) if ok.all() else int(np.argmin(ok))
    return raw[:n]


def ends_problem(raw: np.ndarray, data_length: int, flag: Any) -> str | None:
    """What is wrong with a commit record, or None when it is a valid one (torn tail included).

    A torn write leaves only fill (0) after the committed prefix: the chunks are written in
    order. Anything else there, an end past the per-frame arrays' length, or an episode whose
    first/last frame is not flagged ``is_first``/``is_last`` is damage. ``flag(key, rows)``
    reads a flag array at ``rows``."""
    ends = committed_ends(raw)
    n = len(ends)
    if n < len(raw) and raw[n:].any():
        bad = n + int(np.flatnonzero(raw[n:])[0])
        after = f"after {int(raw[n - 1])}" if n else "first entry"
        return f"episode {n} ends at {int(raw[n])}, {after}, and episode {bad} at {int(raw[bad])}: not increasing"
    if n == 0:
        return None
    if int(ends[-1]) > data_length:
        return f"the last episode ends at frame {int(ends[-1])}, the per-frame arrays hold {data_length}"
    starts = np.concatenate([[0], ends[:-1]])
    for key, rows in (("is_last", ends - 1), ("is_first", starts)):
        ok = flag(key, rows)
        if not ok.all():
            i = int(np.argmin(ok))
            return f"episode {i} ({int(starts[i])}..{int(ends[i])}) has no {key} flag at frame {int(rows[i])}"
    return None


_NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
"""Write errors that mean "no room": disk full, quota, file size limit."""


def _remove_temporaries(root: Path) -> None:
    """Delete this process's leftover temporary chunk files under ``root`` (after a failed write)."""
    for p in root.rglob(f"*.{os.getpid()}.tmp"):
        p.unlink(missing_ok=True)


def _damaged_metadata(root: Path, error: Exception) -> str:
    """Name the first ``zarr.json`` under ``root`` that does not parse."""
    for meta in sorted(root.rglob("zarr.json")):
        try:
            json.loads(meta.read_text())
        except (ValueError, UnicodeDecodeError):
            return f"{meta} is not valid JSON (damaged metadata; restore it from a copy of the store)"
    return f"its metadata does not read ({type(error).__name__}: {error})"


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _create_frame_array(group: zarr.Group, key: str, shape: tuple[int, ...], dtype: Any) -> zarr.Array:
    if is_frame_key(key) or len(shape) >= 3:
        chunks = (FRAME_CHUNK, *shape[1:])
        codec = frame_codec()
    else:
        chunks = (LOWDIM_CHUNK, *shape[1:])
        codec = lowdim_codec()
    return group.create_array(key, shape=shape, dtype=dtype, chunks=chunks, compressors=codec)


class Store:
    """A store on local disk. ``Store.open(path)`` reads; ``mode="a"`` writes (and repairs torn
    writes); ``create=True`` makes a new store when the path does not exist."""

    def __init__(self, path: Path, root: zarr.Group, mode: str):
        self.path = Path(path)
        self.root = root
        self.mode = mode
        self._datasets: dict[str, Dataset] = {}
        self._locks: dict[str, Any] = {}
        self._index: dict[str, list[dict[str, Any]]] | None = None

    # ------------------------------------------------------------------ open / create
    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r", create: bool = False, repair: bool = True) -> Store:
        """``repair=False`` (for ``lps doctor``): open for writing without truncating torn
        writes or syncing the index, so that a damaged dataset can be inspected."""
        path = Path(path)
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', not {mode!r}")
        if not path.exists():
            if not create:
                raise LpsError(f"{path}: no such store")
            if mode != "a":
                raise ValueError("create=True needs mode='a'")
            created = cls._create(path)
            if created is not None:
                return created
            # another process created it first: open its store
        if not (path / "zarr.json").is_file():
            raise LpsError(f"{path}: not an lps store (no zarr.json)")
        try:
            root = zarr.open_group(zarr.storage.LocalStore(path, read_only=(mode == "r")), mode="r" if mode == "r" else "r+")
        except Exception as e:  # zarr raises several types for foreign data
            raise LpsError(f"{path}: not an lps store ({e})") from e
        fmt = root.attrs.get("lps_format")
        if fmt is None:
            raise LpsError(f"{path}: not an lps store (zarr group without the lps_format attribute)")
        if fmt != FORMAT_VERSION:
            raise LpsError(f"{path}: store format {fmt} is not supported (this lps reads format {FORMAT_VERSION})")
        store = cls(path, root, mode)
        if mode == "a" and repair:
            store._repair_and_sync_index()
        return store

    @classmethod
    def _create(cls, path: Path) -> Store | None:
        """Build a new store under a temporary name of its own and rename it into place; None
        when another process's store took the name first (the caller opens that one)."""
        for parent in [path.parent, *path.parent.parents]:
            if parent.exists():
                if not parent.is_dir():
                    raise LpsError(f"{path}: cannot create the store: {parent} is a file, not a directory")
                break
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise LpsError(f"{path}: cannot create the store ({e.strerror})") from None
        tmp = path.with_name(f".{path.name}.creating.{os.getpid()}.{uuid.uuid4().hex[:8]}")
        try:
            root = zarr.open_group(zarr.storage.LocalStore(tmp), mode="w")
            root.attrs.update({"lps_format": FORMAT_VERSION})
            root.create_group("datasets")
            pl.DataFrame([], schema=_INDEX_SCHEMA).write_parquet(tmp / INDEX_FILE)
            try:
                os.rename(tmp, path)  # a store exists whole or not at all
            except OSError as e:
                if e.errno not in (errno.EEXIST, errno.ENOTEMPTY, errno.EISDIR):
                    raise
                return None  # lost the race
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        root = zarr.open_group(zarr.storage.LocalStore(path), mode="r+")
        store = cls(path, root, "a")
        store._index = {}
        return store

    def close(self) -> None:
        for f in self._locks.values():
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        self._locks.clear()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ datasets
    @property
    def dataset_names(self) -> list[str]:
        """Datasets whose commit record exists (one being created by another process, or whose
        creation was killed, is not a dataset yet)."""
        root = self.path / "datasets"
        return sorted(p.name for p in root.iterdir() if (p / "meta" / "episode_ends" / "zarr.json").is_file())

    def __contains__(self, name: str) -> bool:
        return name in self.dataset_names

    def __getitem__(self, name: str) -> Dataset:
        if name not in self._datasets:
            if name not in self.dataset_names:
                have = ", ".join(self.dataset_names) or "none"
                raise LpsError(f"{self.path}: no dataset {name!r} (datasets: {have})")
            self._datasets[name] = Dataset(self, name, self.root["datasets"][name])
        return self._datasets[name]

    def datasets(self) -> Iterator[Dataset]:
        for name in self.dataset_names:
            yield self[name]

    def create_dataset(self, spec: DatasetSpec, exist_ok: bool = True) -> Dataset:
        """Create the group of a dataset with all its arrays (length 0), or return the existing
        one after checking that ``spec`` matches it."""
        if self.mode != "a":
            raise LpsError(f"{self.path}: store is open read-only")
        if spec.name not in self:
            self._lock_dataset(spec.name)
        if spec.name in self:  # (also when another process created it before we held the lock)
            if not exist_ok:
                raise LpsError(f"{self.path}: dataset {spec.name!r} exists")
            ds = self[spec.name]
            diffs = ds.spec.compatible_with(spec)
            if diffs:
                raise LpsError(f"dataset {spec.name!r} exists with other settings: " + "; ".join(diffs))
            return ds
        if spec.name in self.root["datasets"]:  # a creation killed half-way: it holds nothing
            del self.root["datasets"][spec.name]
        # the attributes exist from the start: a concurrent reader never sees a group without them
        g = self.root["datasets"].create_group(spec.name, attributes=spec.to_attrs())
        data = g.create_group("data")
        for key, (shape, dtype) in spec.array_shapes().items():
            _create_frame_array(data, key, (0, *shape), dtype)
        meta = g.create_group("meta")
        for key, (dtype, fill) in META_ARRAYS.items():
            meta.create_array(key, shape=(0,), dtype=dtype, chunks=(META_CHUNK,), fill_value=fill)
        # the commit record exists last: a dataset without it was never created
        meta.create_array("episode_ends", shape=(0,), dtype="int64", chunks=(META_CHUNK,))
        if self._index is not None:
            self._index[spec.name] = []
        return self[spec.name]

    # ------------------------------------------------------------------ index
    @property
    def index(self):  # -> polars.DataFrame
        """One row per episode over all datasets (a polars DataFrame)."""
        rows = [r for ds in self.datasets() for r in self._rows(ds)]
        return pl.DataFrame(rows, schema=_INDEX_SCHEMA)

    def _rows(self, ds: Dataset) -> list[dict[str, Any]]:
        if self._index is not None and len(self._index.get(ds.name, [])) == ds.num_episodes:
            return self._index[ds.name]
        return ds.index_rows()

    def _on_append(self, ds: Dataset, e0: int, rows: list[dict[str, Any]]) -> None:
        """Record the index rows of episodes ``e0, e0+1, ...`` just committed (the caller writes
        the index). The cached rows are extended; rebuilt from the store only when out of step."""
        if self._index is None:  # (a store opened without repair): built from the store, these included
            self._index = {d.name: d.index_rows() for d in self.datasets()}
            return
        have = self._index.setdefault(ds.name, [])
        if len(have) == e0:
            have.extend(rows)
        else:
            self._index[ds.name] = ds.index_rows()  # committed episodes, these included

    def _write_index(self) -> None:
        """Rewrite ``index.parquet``. Datasets this process does not write may be appended to by
        other processes (one writer per dataset): their rows are refreshed from the store, and
        the rewrite is serialized by a store-wide lock, so the last writer's index is whole."""
        index = self._index if self._index is not None else {}
        lock_dir = self.path / ".locks"
        lock_dir.mkdir(exist_ok=True)
        with open(lock_dir / "index.lock", "a+") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            for name in self.dataset_names:
                if name in self._locks:
                    continue  # ours: the cached rows are current
                ds = self[name]
                ds._ends = None  # re-read the commit record another process may have extended
                if len(index.get(name, [])) != ds.num_episodes:
                    ds._source_ids = None
                    index[name] = ds.index_rows()
            self._index = index
            rows = [r for name in sorted(index) for r in index[name]]
            tmp = self.path / f"{INDEX_FILE}.{os.getpid()}.tmp"
            try:
                pl.DataFrame(rows, schema=_INDEX_SCHEMA).write_parquet(tmp)
                os.replace(tmp, self.path / INDEX_FILE)
            except Exception as e:  # polars reports a full disk as its own error type
                tmp.unlink(missing_ok=True)
                if isinstance(e, OSError) and e.errno not in _NO_SPACE:
                    raise
                raise LpsError(
                    f"{self.path}: cannot write {INDEX_FILE} ({e}); the episodes are committed, the "
                    "index is rebuilt at the next open for writing: free space and re-run"
                ) from None

    def _repair_and_sync_index(self) -> None:
        repaired = []
        for ds in self.datasets():
            if "episode_ends" not in ds.group["meta"]:
                continue
            needs = any(a.shape[0] > ds.num_frames for _, a in ds.group["data"].arrays()) or any(
                a.shape[0] > ds.num_episodes for _, a in ds.group["meta"].arrays()
            )
            if needs:
                try:
                    self._lock_dataset(ds.name)
                except LpsError:
                    continue  # another process is appending to it: those rows are not torn
                repaired += ds.repair()
        self.repaired = repaired
        counts = {ds.name: ds.num_episodes for ds in self.datasets()}
        try:
            df = pl.read_parquet(self.path / INDEX_FILE)
            have = dict(df.group_by("dataset").len().iter_rows()) if len(df) else {}
            in_step = {k: v for k, v in counts.items() if v} == have
        except Exception:
            in_step = False
        if in_step:  # the index on disk is current: keep its rows (appends extend them)
            self._index = {name: [] for name in counts}
            for row in df.iter_rows(named=True):
                self._index[row["dataset"]].append(row)
        else:
            self._index = {ds.name: ds.index_rows() for ds in self.datasets()}
            self._write_index()

    # ------------------------------------------------------------------ locking
    def _lock_dataset(self, name: str) -> None:
        """One writer per dataset group (zarr does not protect concurrent writes)."""
        if self.mode != "a":
            raise LpsError(f"{self.path}: store is open read-only")
        if name in self._locks:
            return
        lock_dir = self.path / ".locks"
        lock_dir.mkdir(exist_ok=True)
        f = open(lock_dir / f"{name}.lock", "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise LpsError(f"{self.path}: dataset {name!r} is being written by another process") from None
        self._locks[name] = f


_INDEX_SCHEMA = {
    "dataset": pl.Utf8,
    "episode": pl.Int64,
    "start": pl.Int64,
    "length": pl.Int64,
    "source_id": pl.Utf8,
    "success": pl.Boolean,
    "seed": pl.Int64,
    "language": pl.Utf8,
    "embodiment": pl.Utf8,
    "task": pl.Utf8,
    "source": pl.Utf8,
}
