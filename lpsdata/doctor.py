"""``lps doctor``: verify that everything a store has committed is present and decodes, and
repair what can be repaired without guessing.

Checked, per dataset:

* ``meta/episode_ends`` (the commit record): increasing, within the per-frame arrays, each
  episode's first and last frame flagged (:func:`lpsdata.store.ends_problem`);
* every chunk of every per-frame array under the committed frames (flow arrays: under the
  episodes whose flow is committed) is on disk and decodes;
* the per-episode arrays under ``meta/`` read back, and the chunks of ``episode_ends`` and
  ``source_id`` (never all fill values) are on disk.

Each finding names the dataset, the array and the chunk file. Along the way a digest
(sha256 of the committed values) is taken of every array: two stores, or one store before and
after an operation, hold the same data exactly when their digests match.

``repair=True`` fixes what the store itself can restore:

* a damaged commit record is rebuilt from the ``is_last``/``is_first`` flags (each episode's
  end is its last frame's ``is_last`` followed by the next one's ``is_first``), when the flags
  give at least as many episodes as the record holds and their source ids are written;
* a missing or corrupt flow chunk is deleted and the episodes it covers are marked as not
  computed, so ``lps flow compute`` recomputes them;
* torn writes are truncated and the index rebuilt (what opening a store for writing does).

Lost images, actions or other source data cannot be made up: they are reported with the
episodes they belong to, to be re-ingested.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lpsdata.chunks import _Layout
from lpsdata.errors import LpsError
from lpsdata.flow import flow_compute_command, flow_done, flow_done_key
from lpsdata.schema import FLOW_PREFIX, array_dir, flow_key
from lpsdata.store import META_CHUNK, Dataset, Store, ends_problem

REQUIRED_META = ("episode_ends", "source_id")
"""Per-episode arrays whose chunks always exist (their values are never all fill values)."""


@dataclass
class Finding:
    dataset: str
    array: str
    """``data/<key>`` or ``meta/<key>``."""
    problem: str
    chunk: str | None = None
    """The chunk file, when the problem is one chunk."""
    episodes: list[int] = field(default_factory=list)
    """Episodes whose rows the problem touches."""
    repaired: str | None = None
    """What ``repair`` did about it (None: not repaired)."""

    def line(self) -> str:
        where = f"{self.dataset}/{self.array}" + (f" chunk {self.chunk}" if self.chunk else "")
        eps = ""
        if self.episodes:
            shown = ", ".join(map(str, self.episodes[:5])) + (" ..." if len(self.episodes) > 5 else "")
            eps = f" (episode(s) {shown})"
        fix = f" -> repaired: {self.repaired}" if self.repaired else ""
        return f"{where}: {self.problem}{eps}{fix}"


@dataclass
class DoctorReport:
    path: str
    findings: list[Finding] = field(default_factory=list)
    datasets: int = 0
    chunks: int = 0
    """Chunk files read and decoded."""
    digests: dict[str, dict[str, str]] = field(default_factory=dict)
    """``{dataset: {array: sha256 of its committed values}}``."""
    repaired: list[str] = field(default_factory=list)
    """Torn writes truncated when the store was reopened after the repairs."""

    @property
    def unrepaired(self) -> list[Finding]:
        return [f for f in self.findings if not f.repaired]

    @property
    def ok(self) -> bool:
        return not self.unrepaired

    def summary(self) -> str:
        lines = [f.line() for f in self.findings]
        lines += [f"truncated torn write: {r}" for r in self.repaired]
        n = self.datasets
        if self.ok:
            state = "repaired" if self.findings else "ok"
            lines.append(f"{self.path}: {state}: {n} dataset(s), {self.chunks} chunk(s) verified")
        else:
            lines.append(
                f"{self.path}: {len(self.unrepaired)} problem(s) in {n} dataset(s), {self.chunks} chunk(s) verified"
                + ("" if any(f.repaired for f in self.findings) else "; `lps doctor --repair` fixes what it can")
            )
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path, "ok": self.ok, "datasets": self.datasets, "chunks": self.chunks, "digests": self.digests,
            "repaired_torn_writes": self.repaired,
            "findings": [f.__dict__ for f in self.findings],
        }


def check_store(path: str | Path, repair: bool = False) -> DoctorReport:
    """Verify the store at ``path`` (see the module docstring); with ``repair``, fix what can be fixed."""
    path = Path(path)
    report = DoctorReport(str(path))
    store = Store.open(path, mode="a" if repair else "r", repair=False)
    try:
        report.datasets = len(store.dataset_names)
        for name in store.dataset_names:
            try:
                ds = store[name]
            except LpsError as e:  # damaged metadata: nothing of it can be checked
                report.findings.append(Finding(name, "zarr.json", str(e)))
                continue
            if repair:
                ds._require_writable()
            _check_dataset(ds, report, repair)
    finally:
        store.close()
    if repair and not any(f.array == "meta/episode_ends" and not f.repaired for f in report.findings):
        with Store.open(path, mode="a") as s:  # torn writes, index
            report.repaired = list(s.repaired)
    return report


def _digest(h: Any) -> str:
    return h.hexdigest()[:16]


def _check_dataset(ds: Dataset, report: DoctorReport, repair: bool) -> None:
    raw = np.asarray(ds.group["meta/episode_ends"][:], np.int64)
    problem = ends_problem(raw, ds._data_length(), ds._flag)
    if problem:
        f = Finding(ds.name, "meta/episode_ends", f"damaged commit record: {problem}")
        report.findings.append(f)
        if not repair:
            return
        f.repaired = ds.rebuild_episode_ends()
        if not f.repaired:
            f.problem += "; the is_first/is_last flags do not give the episodes back: restore the store from a copy"
            return
    ends = ds.episode_ends
    n, e = ds.num_frames, ds.num_episodes
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    digests: dict[str, str] = {}
    spec_keys = set(ds.spec.array_shapes())
    for key in ds.keys:
        if key in spec_keys:
            rows = [(0, n)]
        elif key.startswith(FLOW_PREFIX):
            done = flow_done(ds, key[len(FLOW_PREFIX):])
            rows = [(int(starts[i]), int(ends[i])) for i in np.flatnonzero(done)]
        else:
            rows = [(0, min(n, ds.group["data"][key].shape[0]))]
        digests[f"data/{key}"] = _check_frame_array(ds, key, rows, starts, ends, report, repair)
    for key, a in ds.group["meta"].arrays():
        if key == "episode_ends":
            continue
        h = hashlib.sha256()
        if key in REQUIRED_META:
            _missing_meta_chunks(ds, key, e, report)
        try:
            vals = a[:e]
        except Exception as err:  # zarr wraps codec errors in its async machinery
            report.findings.append(Finding(ds.name, f"meta/{key}", f"does not read ({type(err).__name__}: {err})"))
            continue
        h.update(json.dumps([str(v) for v in vals]).encode() if vals.dtype.kind in "OTU" else np.ascontiguousarray(vals).tobytes())
        digests[f"meta/{key}"] = _digest(h)
    _missing_meta_chunks(ds, "episode_ends", e, report)
    digests["meta/episode_ends"] = _digest(hashlib.sha256(ends.tobytes()))
    report.digests[ds.name] = digests


def _missing_meta_chunks(ds: Dataset, key: str, e: int, report: DoctorReport) -> None:
    root = array_dir(ds.store.path, ds.name, key, group="meta")
    for i in range(-(-e // META_CHUNK)):
        p = root / "c" / str(i)
        if not p.is_file():
            eps = list(range(i * META_CHUNK, min(e, (i + 1) * META_CHUNK)))
            report.findings.append(Finding(ds.name, f"meta/{key}", "missing chunk", str(p), eps))


def _episodes_of(lo: int, hi: int, ends: np.ndarray) -> list[int]:
    first = int(np.searchsorted(ends, lo, side="right"))
    last = int(np.searchsorted(ends, hi - 1, side="right"))
    return list(range(first, min(last, len(ends) - 1) + 1))


def _check_frame_array(ds: Dataset, key: str, rows: list[tuple[int, int]], starts: np.ndarray,
                       ends: np.ndarray, report: DoctorReport, repair: bool) -> str:
    """Read and decode every chunk under ``rows``; returns the digest of those rows."""
    adir = array_dir(ds.store.path, ds.name, key)
    lay = _Layout(adir)
    h = hashlib.sha256()
    if not lay.simple:  # not a layout this store writes: zarr reads it
        try:
            for lo, hi in rows:
                h.update(np.ascontiguousarray(ds.group["data"][key][lo:hi]).tobytes())
        except Exception as err:
            report.findings.append(Finding(ds.name, f"data/{key}", f"does not read ({type(err).__name__}: {err})"))
        return _digest(h)
    n = lay.chunk[0]
    bad: list[tuple[int, Finding]] = []  # (chunk index, finding)
    cache: tuple[int, np.ndarray | None] | None = None
    for lo, hi in rows:
        for i in range(lo // n, (hi - 1) // n + 1 if hi > lo else lo // n):
            if cache is None or cache[0] != i:
                p = lay.chunk_path(adir, i)
                chunk = None
                try:
                    chunk = lay.decode(p.read_bytes(), p)
                    report.chunks += 1
                except FileNotFoundError:
                    problem = "missing chunk"
                except LpsError:
                    problem = "corrupt chunk (does not decode)"
                if chunk is None:
                    a, b = i * n, min((i + 1) * n, lay.shape[0])
                    bad.append((i, Finding(ds.name, f"data/{key}", problem, str(p), _episodes_of(a, b, ends))))
                cache = (i, chunk)
            chunk = cache[1]
            if chunk is not None:
                a, b = max(lo, i * n), min(hi, (i + 1) * n)
                h.update(np.ascontiguousarray(chunk[a - i * n : b - i * n]).tobytes())
    if bad and repair and key.startswith(FLOW_PREFIX):
        _forget_flow(ds, key[len(FLOW_PREFIX):], bad)
    report.findings += [f for _, f in bad]
    return _digest(h)


def _forget_flow(ds: Dataset, cam: str, bad: list[tuple[int, Finding]]) -> None:
    """Delete bad flow chunks and mark their episodes' flow as not computed."""
    rows = ds.frame_writer(flow_key(cam))
    flags = ds.frame_writer(flow_done_key(cam), group="meta")
    for i, f in bad:
        rows.remove_chunk(i)
        for ep in f.episodes:
            flags[ep : ep + 1] = np.zeros(1, bool)
        f.repaired = f"chunk removed, flow of episode(s) {f.episodes} marked not computed: run `{flow_compute_command(ds, cam)}`"
