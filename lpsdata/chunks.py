"""Direct access to the store's frame arrays (images, flow): fast window reads and row writes.

Zarr's general read path costs about 1 ms per slice here, mostly in its async machinery; a
16-frame window of an 84 px camera needs 0.15 ms of actual I/O and decompression. The
frame arrays this store writes have one simple layout (zarr v3 spec: regular chunk grid,
chunked along time only, default ``/`` chunk keys, ``bytes`` + optional ``blosc`` or ``zstd``),
which this module reads and writes directly (:class:`FrameReader`, :class:`FrameWriter`).
Anything else falls back to zarr, so neither is ever wrong, only sometimes slower.

Every chunk of a frame array is written whole (:class:`FrameWriter` never skips a chunk, not
even one of fill values), so a chunk file missing inside the array's length is lost data: the
reader raises :class:`~lpsdata.errors.LpsError` naming the file, as it does for a chunk that
does not decode. It never serves fill values in their place.
``tests/lpsdata/test_loader.py`` and ``tests/lpsdata/test_chunks.py`` check them against zarr.

Decoded chunks are kept in one least-recently-used cache per process, bounded in bytes
(``LPS_CHUNK_CACHE_MB``, default 1024): a random window of 16 frames usually straddles two
chunks, so without it every window decodes 32 frames; a target dataset of a few dozen demos
fits whole and is then served from memory, like Diffusion Policy's in-memory replay buffer.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numcodecs import Blosc, Zstd

from lpsdata.errors import LpsError
from lpsdata.schema import array_dir


class ChunkCache:
    """LRU of decoded chunks, bounded in bytes, shared by every reader of a process."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self.bytes = 0
        self._items: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()

    def get(self, key: tuple[str, int]) -> np.ndarray | None:
        hit = self._items.get(key)
        if hit is not None:
            self._items.move_to_end(key)
        return hit

    def drop(self, key: tuple[str, int]) -> None:
        old = self._items.pop(key, None)
        if old is not None:
            self.bytes -= old.nbytes

    def put(self, key: tuple[str, int], value: np.ndarray) -> None:
        if value.nbytes > self.max_bytes:
            return
        self.drop(key)
        self._items[key] = value
        self.bytes += value.nbytes
        while self.bytes > self.max_bytes:
            _, old = self._items.popitem(last=False)
            self.bytes -= old.nbytes


CACHE = ChunkCache(int(float(os.environ.get("LPS_CHUNK_CACHE_MB", "1024")) * 2**20))


def _open_zarr(array_dir: Path, mode: str):
    import zarr  # only for layouts this module does not read itself

    return zarr.open_array(str(array_dir), mode=mode)


_SHUFFLE = {"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}


class _Layout:
    """The parsed ``zarr.json`` of one frame array, and whether this module handles it directly."""

    def __init__(self, array_dir: Path):
        meta_file = array_dir / "zarr.json"
        self.mtime_ns = meta_file.stat().st_mtime_ns  # changes whenever the array is resized or recreated
        meta = json.loads(meta_file.read_text())
        self.shape = tuple(meta["shape"])
        self.dtype = np.dtype(meta["data_type"]) if meta["data_type"] != "bool" else np.dtype(bool)
        self.chunk = tuple(meta["chunk_grid"]["configuration"]["chunk_shape"])
        self.fill = meta.get("fill_value", 0)
        codecs = meta["codecs"]
        names = [c["name"] for c in codecs]
        enc = meta["chunk_key_encoding"]
        self.simple = (
            meta["chunk_grid"]["name"] == "regular"
            and self.chunk[1:] == self.shape[1:]
            and enc["name"] == "default"
            and enc.get("configuration", {}).get("separator", "/") == "/"
            and names in (["bytes"], ["bytes", "blosc"], ["bytes", "zstd"])
            and (codecs[0].get("configuration", {}).get("endian", "little") == "little" or self.dtype.itemsize == 1)
        )
        self.codec = None  # the compressor, as zarr's own codecs of these names call it
        if "blosc" in names:
            cfg = codecs[names.index("blosc")].get("configuration", {})
            self.codec = Blosc(
                cname=cfg.get("cname", "lz4"),
                clevel=int(cfg.get("clevel", 5)),
                shuffle=_SHUFFLE.get(cfg.get("shuffle", "shuffle"), 1),
                blocksize=int(cfg.get("blocksize", 0)),
            )
        elif "zstd" in names:
            cfg = codecs[names.index("zstd")].get("configuration", {})
            self.codec = Zstd(level=int(cfg.get("level", 0)), checksum=bool(cfg.get("checksum", False)))
        tail = "/".join("0" for _ in self.shape[1:])
        self._tail = f"/{tail}" if tail else ""

    def cache_key(self, array_dir: Path) -> str:
        """Key of this array's chunks in :data:`CACHE` (a resized or recreated array gets a new one)."""
        return f"{array_dir.resolve()}@{self.mtime_ns}"

    def chunk_path(self, array_dir: Path, i: int) -> Path:
        return array_dir / "c" / f"{i}{self._tail}"

    def decode(self, raw: bytes, path: Path | None = None) -> np.ndarray:
        """One chunk file's bytes -> the chunk; :class:`LpsError` naming ``path`` when they do not decode."""
        try:
            buf = self.codec.decode(raw) if self.codec is not None else raw
            return np.frombuffer(buf, dtype=self.dtype).reshape(self.chunk)
        except Exception as e:  # numcodecs raises RuntimeError/ValueError; a short buffer, ValueError
            raise LpsError(f"{path}: corrupt chunk, it does not decode ({type(e).__name__}: {e}); run `lps doctor`") from None

    def encode(self, chunk: np.ndarray) -> bytes:
        data = np.ascontiguousarray(chunk, self.dtype)
        return bytes(self.codec.encode(data)) if self.codec is not None else data.tobytes()


class FrameReader:
    """``reader[start:stop]`` of one frame array, by reading chunk files directly."""

    def __init__(self, array_dir: str | Path, cache: ChunkCache | None = None):
        self.dir = Path(array_dir)
        self._layout = lay = _Layout(self.dir)
        self._key = lay.cache_key(self.dir)
        self.shape, self.dtype, self.chunk, self.fill = lay.shape, lay.dtype, lay.chunk, lay.fill
        self._zarr = None if lay.simple else _open_zarr(self.dir, "r")
        self._cache = CACHE if cache is None else cache

    def _chunk(self, i: int) -> np.ndarray:
        hit = self._cache.get((self._key, i))
        if hit is not None:
            return hit
        path = self._layout.chunk_path(self.dir, i)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            n = self.chunk[0]
            raise LpsError(
                f"{path}: missing chunk (rows {i * n}..{min((i + 1) * n, self.shape[0]) - 1} of {self.dir}); run `lps doctor`"
            ) from None
        out = self._layout.decode(raw, path)
        if len(out) == self.chunk[0] and (i + 1) * self.chunk[0] <= self.shape[0]:
            self._cache.put((self._key, i), out)  # only whole chunks: a growing tail may change
        return out

    def __getitem__(self, sl: slice) -> np.ndarray:
        start, stop, step = sl.indices(self.shape[0])
        if step != 1:
            raise ValueError("FrameReader reads contiguous ranges only")
        if self._zarr is not None:
            try:
                return self._zarr[start:stop]
            except Exception as e:  # zarr's errors arrive wrapped in its async machinery
                raise LpsError(f"{self.dir}: rows {start}..{stop - 1} do not read ({type(e).__name__}: {e})") from None
        if stop <= start:
            return np.zeros((0, *self.shape[1:]), self.dtype)
        n = self.chunk[0]
        c0, c1 = start // n, (stop - 1) // n
        if c0 == c1:
            return self._chunk(c0)[start - c0 * n : stop - c0 * n]
        parts = [self._chunk(c) for c in range(c0, c1 + 1)]
        parts[0] = parts[0][start - c0 * n :]
        parts[-1] = parts[-1][: stop - c1 * n]
        return np.concatenate(parts)


class FrameWriter:
    """``writer[start:stop] = rows`` into an existing frame array, by writing chunk files directly.

    For one writer process (the dataset's lock holder) that fills rows of an array whose length
    is already set, as the flow stage does. Every chunk file is written whole to a temporary name
    and renamed, so a kill leaves each chunk either as it was or fully updated (and a failed
    write, e.g. on a full disk, leaves no temporary file behind). A chunk only
    partly covered by a write keeps its other rows (read from disk, or from the previous write,
    which is kept in memory). Other layouts go through zarr."""

    def __init__(self, array_dir: str | Path):
        self.dir = Path(array_dir)
        self._layout = lay = _Layout(self.dir)
        self.shape, self.dtype, self.chunk = lay.shape, lay.dtype, lay.chunk
        self._zarr = None  # opened on first write when the layout is not the simple one
        self._last: tuple[int, np.ndarray] | None = None  # the last chunk written, decoded
        self._dirs: set[Path] = set()
        self._key = lay.cache_key(self.dir)

    def _current(self, i: int) -> np.ndarray:
        if self._last is not None and self._last[0] == i:
            return self._last[1].copy()
        path = self._layout.chunk_path(self.dir, i)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:  # a chunk not written yet (rows being added)
            return np.full(self.chunk, self._layout.fill, dtype=self.dtype)
        return self._layout.decode(raw, path).copy()

    def _put(self, i: int, chunk: np.ndarray | None = None, raw: bytes | None = None, atomic: bool = True) -> None:
        path = self._layout.chunk_path(self.dir, i)
        if path.parent not in self._dirs:
            os.makedirs(path.parent, exist_ok=True)
            self._dirs.add(path.parent)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp") if atomic else path
        try:
            with open(tmp, "wb") as f:
                f.write(self._layout.encode(chunk) if raw is None else raw)
            if atomic:
                os.replace(tmp, path)
        except BaseException:  # a full disk, Ctrl-C: the chunk stays as it was, and no temporary is left
            if atomic:
                tmp.unlink(missing_ok=True)
            raise
        self._last = (i, chunk) if chunk is not None else None
        CACHE.drop((self._key, i))

    def _check(self, start: int, rows: np.ndarray) -> int:
        stop = start + len(rows)
        if not 0 <= start <= stop <= self.shape[0] or rows.shape[1:] != self.shape[1:]:
            raise ValueError(f"rows of shape {rows.shape} at {start} for an array of shape {self.shape}")
        return stop

    def prepare(self, start: int, rows: np.ndarray) -> PreparedRows:
        """Encode the chunks that ``rows`` (written at ``start``) cover whole; the rest stays raw.
        Needs no lock: workers call it and hand the result to the one writer."""
        rows = np.asarray(rows)
        stop = self._check(start, rows)
        n = self.chunk[0]
        first, end = -(-start // n), stop // n  # the chunks covered whole: [first, end)
        if not self._layout.simple or first >= end:
            return PreparedRows(start, {}, [(start, rows)])
        whole = {i: self._layout.encode(rows[i * n - start : (i + 1) * n - start]) for i in range(first, end)}
        parts = [(lo, rows[lo - start : hi - start]) for lo, hi in ((start, first * n), (end * n, stop)) if hi > lo]
        return PreparedRows(start, whole, parts)

    def remove_chunk(self, i: int) -> None:
        """Delete chunk file ``i`` (``lps doctor --repair`` drops a bad flow chunk this way; its
        rows read as missing until they are written again)."""
        self._layout.chunk_path(self.dir, i).unlink(missing_ok=True)
        if self._last is not None and self._last[0] == i:
            self._last = None
        CACHE.drop((self._key, i))

    def write(self, prepared: PreparedRows, fresh: bool = False) -> None:
        """Write what :meth:`prepare` made (in this process or another).

        ``fresh=True`` promises that no committed row lives in the chunks the rows cover whole
        (the flow stage: they belong to one episode that is not committed yet). Those are then
        written in place, without the temporary file and rename: a torn one is rewritten by
        the rerun that recomputes the episode."""
        for i, raw in prepared.whole.items():
            self._put(i, raw=raw, atomic=not fresh)
        for lo, rows in prepared.parts:
            self[lo : lo + len(rows)] = rows

    def __setitem__(self, sl: slice, rows: np.ndarray) -> None:
        start, stop, step = sl.indices(self.shape[0])
        if step != 1:
            raise ValueError("FrameWriter writes contiguous ranges only")
        rows = np.asarray(rows)
        if rows.shape != (stop - start, *self.shape[1:]):
            raise ValueError(f"rows of shape {rows.shape} for [{start}:{stop}] of an array of shape {self.shape}")
        if not self._layout.simple:
            if self._zarr is None:
                self._zarr = _open_zarr(self.dir, "r+")
            self._zarr[start:stop] = rows
            return
        n = self.chunk[0]
        for i in range(start // n, (stop - 1) // n + 1 if stop > start else start // n):
            lo, hi = max(start, i * n), min(stop, (i + 1) * n)
            if lo == i * n and hi == (i + 1) * n:
                chunk = np.ascontiguousarray(rows[lo - start : hi - start], self.dtype)
            else:
                chunk = self._current(i)
                chunk[lo - i * n : hi - i * n] = rows[lo - start : hi - start]
            self._put(i, chunk)


def frame_reader(store_path: str | Path, dataset: str, key: str, group: str = "data", cache: ChunkCache | None = None) -> FrameReader:
    """The reader of one array of a store (needs no :class:`~lpsdata.store.Store`: loader and flow
    workers read committed rows this way)."""
    return FrameReader(array_dir(store_path, dataset, key, group), cache)


def frame_writer(store_path: str | Path, dataset: str, key: str, group: str = "data") -> FrameWriter:
    """The writer of one array of a store, without the dataset's lock: only for rows that no
    committed episode uses (a flow worker's chunks wholly inside the episode it computed).
    Every other write goes through :meth:`lpsdata.store.Dataset.frame_writer`, which holds the lock."""
    return FrameWriter(array_dir(store_path, dataset, key, group))


@dataclass
class PreparedRows:
    """Rows ready for :meth:`FrameWriter.write`: whole chunks already encoded, the rest raw."""

    start: int
    whole: dict[int, bytes]
    parts: list[tuple[int, np.ndarray]]
