"""The one driver from a source to the store: where the episodes a reader gives become
committed episodes of one store dataset, the same way for every source.

A *reader* (one per source, in this package) turns one unit of work (a bag, a video, an HDF5
file, a LeRobot episode, an RLDS dataset) into a :class:`Reading`: the dataset spec and an
iterator of episodes. :func:`ingest` does the rest:

1. it peeks at the store (read-only) for the dataset's spec and its stored source ids, which
   each reader gets to skip stored episodes without decoding them (a re-run resumes);
2. per unit, ``read(unit, stored)``: a unit whose reader raises :class:`LpsError`, or whose spec
   does not match the dataset, is skipped whole (readers decode a unit before returning, so
   nothing of it is written). An error *while* a unit's episodes stream (a reader that decodes
   as it goes) stops the ingest; what was committed stays, and a re-run resumes;
3. the store and the dataset are created at the first episode to append, once that episode is
   checked against the spec: a source that fails before leaves the store untouched;
4. one writer thread appends the episodes in atomic batches (:class:`Appender`) while the next
   ones decode; normalization statistics are computed at the end;
5. when no unit read, nothing was written and the error is raised (the unit's own message for a
   single unit); when some did, the good ones are kept and :class:`LpsError` names the bad ones,
   unless ``skip_bad`` accepts them (the report lists them).

Also here: the threads that readers decode with (:func:`map_ordered`, :func:`default_workers`),
and :func:`ingest_files` for recordings resampled to a rate (bags, videos), whose size and rate
a later ingest into an existing dataset inherits.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.schema import DatasetSpec, Episode, check_image_size
from lpsdata.stats import compute_stats
from lpsdata.store import Dataset, Store


# --------------------------------------------------------------------------- what a reader gives
@dataclass
class Reading:
    """What a reader gives for one unit of work.

    ``episodes`` yields each :class:`Episode` to append, and the source id (a ``str``) of each
    episode it skipped because the store holds it. The other fields may grow while ``episodes``
    is consumed (a reader that decodes as it goes); the driver reads them after."""

    spec: DatasetSpec | None
    """The dataset the episodes belong to; ``None`` only for a reader that knows it once one
    episode is decoded (its action width): set before that episode is yielded."""
    episodes: Iterable[Episode | str]
    notes: list[str] = field(default_factory=list)
    worst_skew_s: float = 0.0
    """Worst distance between a stored tick and the source sample it took (resampling sources)."""
    decoded: int = 0
    """Source frames decoded."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Episodes the reader's filters left out, by reason (``"shorter than 6 steps": 2``)."""
    close: Callable[[], None] | None = None
    """Releases what the reader holds open (a simulator, a file); called once the unit is done."""


@dataclass
class IngestReport:
    """What one ingest did; ``summary()`` is what the CLI prints."""

    dataset: str
    unit: str = "file"
    """What the work items were: ``file``, ``episode`` (a LeRobot dataset) or ``dataset`` (RLDS)."""
    files_ok: list[str] = field(default_factory=list)
    """The units that were read (files, or episodes for ``unit="episode"``)."""
    skipped: list[tuple[str, str]] = field(default_factory=list)
    """``(unit, reason)`` of every unit that was not ingested."""
    episodes_added: int = 0
    episodes_existing: int = 0
    frames_added: int = 0
    decoded: int = 0
    """Source frames decoded."""
    worst_skew_s: float = 0.0
    dropped: dict[str, int] = field(default_factory=dict)
    """Episodes left out by the source's filters, by reason."""
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    read_seconds: float = 0.0
    """Time spent reading and decoding (main thread)."""
    write_seconds: float = 0.0
    """Time spent appending (writer thread; overlaps reading)."""

    @property
    def frames_per_s(self) -> float:
        return self.frames_added / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        """What the CLI prints."""
        files = f"{len(self.files_ok)} file(s) ingested, " if self.unit == "file" else ""
        lines = [
            f"{self.dataset}: {files}{self.episodes_added} episode(s) added "
            f"({self.frames_added} frames), {self.episodes_existing} already in the store; {self.seconds:.1f} s"
        ]
        if self.dropped:
            lines.append("dropped " + ", ".join(f"{n} episode(s) {why}" for why, n in self.dropped.items()))
        if self.worst_skew_s:
            lines.append(f"worst timestamp skew: {self.worst_skew_s * 1000:.1f} ms")
        lines += [f"note: {n}" for n in self.notes]
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)} {self.unit}(s):")
            lines += [f"  {f}: {why}" for f, why in self.skipped]
        return "\n".join(lines)


# --------------------------------------------------------------------------- the store side
def existing_spec(store_path: str | Path, dataset: str) -> DatasetSpec | None:
    """The spec of ``dataset`` when the store exists and holds it (read-only peek)."""
    store_path = Path(store_path)
    if not (store_path / "zarr.json").is_file():
        return None
    with Store.open(store_path, mode="r") as s:
        return s[dataset].spec if dataset in s else None


def stored_source_ids(store_path: str | Path, dataset: str) -> frozenset[str]:
    """Source ids of the episodes ``dataset`` holds (empty when the store or dataset is missing)."""
    store_path = Path(store_path)
    if not (store_path / "zarr.json").is_file():
        return frozenset()
    with Store.open(store_path, mode="r") as s:
        return frozenset(s[dataset].source_ids) if dataset in s else frozenset()


class Appender:
    """Appends episodes to one dataset from one background thread, so that decoding the next
    episodes overlaps writing these (OpenCV, blosc and file I/O release the GIL); it is still
    the dataset's only writer. The queue holds one episode and a batch is bounded (see
    ``BATCH_FRAMES``), so memory stays bounded whatever the source's size. An error of the
    writer is raised in the main thread at the next :meth:`put` or by :meth:`close`."""

    BATCH_FRAMES = 1024
    BATCH_BYTES = 64 * 2**20
    """The writer commits episodes in batches of about this many frames, or of image bytes,
    whichever comes first (one array growth per batch instead of per episode: with 256 frames
    per batch the commits cost twice as much per frame; a kill loses at most the uncommitted
    batch, which a re-run ingests again)."""

    def __init__(self, ds: Dataset, report: IngestReport, background: bool = True):
        self.ds = ds
        self.report = report
        self.error: BaseException | None = None
        self.background = background
        ds.source_ids  # noqa: B018  (loaded here, before the writer thread uses the dataset)
        if background:
            self.queue: queue.Queue[Episode | None] = queue.Queue(maxsize=1)
            self.thread = threading.Thread(target=self._run, name="lps-ingest-writer", daemon=True)
            self.thread.start()

    def _append(self, episodes: list[Episode]) -> None:
        t0 = time.perf_counter()
        new = {e.source_id: e.length for e in episodes if not self.ds.has_episode(e.source_id)}
        added = self.ds.append_episodes(episodes)
        self.report.write_seconds += time.perf_counter() - t0
        self.report.episodes_added += added
        self.report.episodes_existing += len(episodes) - added
        self.report.frames_added += sum(new.values())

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
        """Commit every queued episode (or fail) before returning."""
        if self.background:
            self.queue.put(None)
            self.thread.join()
            self.background = False


# --------------------------------------------------------------------------- the driver
def ingest(
    store_path: str | Path,
    dataset: str,
    units: Sequence[Any],
    read: Callable[[Any, frozenset[str]], Reading],
    *,
    unit: str = "file",
    skip_bad: bool = False,
    stats: bool = True,
    progress: bool = False,
    episode_bar: bool = False,
    total: int | None = None,
    background: bool = True,
) -> IngestReport:
    """Ingest ``units`` (files, episodes, ...) into dataset ``dataset`` of the store at
    ``store_path`` (created when missing): ``read(unit, stored)`` returns the unit's
    :class:`Reading` or raises :class:`LpsError`; ``stored`` holds the source ids the dataset
    already has. See the module docstring for what happens to failures.

    ``stats``: compute normalization statistics at the end when episodes were added.
    ``progress``: a progress bar of the units (none for a single unit), or with ``episode_bar``
    of the episodes (``total``: how many are expected). ``background``: append from a writer
    thread (``False``: in the calling thread)."""
    t0 = time.perf_counter()
    report = IngestReport(dataset=dataset, unit=unit)
    old = existing_spec(store_path, dataset)
    stored = stored_source_ids(store_path, dataset) if old is not None else frozenset()
    fixed: DatasetSpec | None = None  # the dataset's spec once a unit has read: the later ones must match it
    store: Store | None = None
    ds: Dataset | None = None
    appender: Appender | None = None
    present = 0  # episodes the readers skipped as stored (counted here: the writer thread updates the report)
    bar = tqdm(total=total if episode_bar else len(units), desc=f"ingest {dataset}", unit="ep" if episode_bar else unit,
               disable=not progress or (not episode_bar and len(units) < 2))
    try:
        for u in units:
            bar.set_postfix_str(Path(str(u)).name)
            try:
                t_read = time.perf_counter()
                reading = read(u, stored)
                report.read_seconds += time.perf_counter() - t_read
                if reading.spec is not None:
                    _check_spec(fixed or old, reading.spec, dataset, first=fixed is None)
                    fixed = fixed or old or reading.spec
            except LpsError as e:
                msg = str(e)
                report.skipped.append((str(u), msg[len(str(u)) + 2:] if msg.startswith(f"{u}: ") else msg))
                bar.update(not episode_bar)
                continue
            items = iter(reading.episodes)
            try:
                while True:
                    t_read = time.perf_counter()
                    item = next(items, None)
                    report.read_seconds += time.perf_counter() - t_read
                    if item is None:
                        break
                    bar.update(episode_bar)
                    if isinstance(item, str):
                        present += 1
                        continue
                    if appender is None:
                        item.arrays(reading.spec)  # check the first episode before creating anything
                        store = Store.open(store_path, mode="a", create=True)
                        ds = store.create_dataset(reading.spec)  # (checks a spec known only now against the stored one)
                        appender = Appender(ds, report, background=background)
                    appender.put(item)
                    del item
            finally:
                if hasattr(items, "close"):
                    items.close()  # a reader's generator releases what it holds
                if reading.close is not None:
                    reading.close()
            _add_unit(report, str(u), reading)
            bar.update(not episode_bar)
        if appender is not None:
            appender.close()
            appender.raise_error()
        if ds is not None and stats and report.episodes_added:
            compute_stats(ds)
    finally:
        bar.close()
        if appender is not None:
            appender.close()  # after an error: what was queued is still committed (a re-run resumes)
        if store is not None:
            store.close()
    report.episodes_existing += present
    report.seconds = time.perf_counter() - t0
    _raise_for_skipped(report, len(units), skip_bad)
    return report


def ingest_files(
    files: Sequence[Path],
    store_path: str | Path,
    dataset: str,
    cfg: Any,
    read_file: Callable[[Path, Any], Reading],
    image_size: tuple[int, int] | None = None,
    skip_bad: bool = False,
    progress: bool = False,
) -> IngestReport:
    """:func:`ingest` of recordings resampled to a rate (bags, videos): ``cfg`` (a dataclass with
    ``image_size`` and ``fps``) is the reader's. The size is ``image_size``, else the existing
    dataset's, else ``cfg.image_size``; the rate is ``cfg.fps``, else the existing dataset's,
    else the first file's, which every later file is resampled to. ``cfg`` is not changed: the
    derived values go to a copy that ``read_file(file, cfg)`` gets."""
    old = existing_spec(store_path, dataset)
    if image_size is None:
        image_size = tuple(old.image_size) if old else cfg.image_size
    fps = cfg.fps if cfg.fps is not None or old is None else float(old.fps)
    file_cfg = replace(cfg, image_size=check_image_size(tuple(image_size)), fps=fps)

    def read(f: Path, stored: frozenset[str]) -> Reading:
        nonlocal file_cfg
        reading = read_file(f, file_cfg)
        if file_cfg.fps is None:
            file_cfg = replace(file_cfg, fps=reading.spec.fps)
        return reading

    return ingest(store_path, dataset, files, read, skip_bad=skip_bad, progress=progress)


def _add_unit(report: IngestReport, name: str, reading: Reading) -> None:
    """Count a unit that was read into the report (its notes named by its file for files)."""
    report.files_ok.append(name)
    report.notes += [f"{Path(name).name}: {n}" for n in reading.notes] if report.unit == "file" else reading.notes
    report.worst_skew_s = max(report.worst_skew_s, reading.worst_skew_s)
    report.decoded += reading.decoded
    for why, n in reading.dropped.items():
        report.dropped[why] = report.dropped.get(why, 0) + n


def _raise_for_skipped(report: IngestReport, units: int, skip_bad: bool) -> None:
    """The error of an ingest that skipped units: none read (nothing was written), or some did
    and ``skip_bad`` does not accept the others."""
    unit = report.unit
    if not report.files_ok:
        if len(report.skipped) == 1:
            f, why = report.skipped[0]
            raise LpsError(f"{f}: {why}")
        raise LpsError(
            f"none of {len(report.skipped)} files could be ingested: "
            + "; ".join(f"{Path(f).name}: {why}" for f, why in report.skipped)
        )
    if report.skipped and not skip_bad:
        raise LpsError(
            f"{len(report.skipped)} of {units} {unit}(s) could not be ingested: "
            + "; ".join(f"{f}: {why}" for f, why in report.skipped)
            + f" (the {len(report.files_ok)} other {unit}(s) were ingested, {report.episodes_added} episode(s) added;"
            f" fix or remove the bad {unit}(s) and re-run, or pass --skip-bad to skip them)"
        )


def _check_spec(have: DatasetSpec | None, new: DatasetSpec, dataset: str, first: bool) -> None:
    """A unit whose spec does not match the dataset (the stored one, or the one the first unit
    of this ingest fixed) is refused before any of it is written."""
    if have is not None and (diffs := have.compatible_with(new)):
        if first:
            raise LpsError(f"dataset {dataset!r} exists with other settings: " + "; ".join(diffs))
        raise LpsError(f"does not match dataset {dataset!r}: " + "; ".join(diffs))


# --------------------------------------------------------------------------- decoding threads
def map_ordered(fn: Callable[[Any], Any], items: Iterator[Any], workers: int, window: int = 32) -> Iterator[Any]:
    """``fn`` over ``items`` in a thread pool, results in input order, at most ``window`` items in
    flight (bounded memory). Worth it because OpenCV's decode and resize release the GIL;
    ``workers <= 1`` runs inline."""
    if workers <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(workers) as pool:
        pending: deque = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) >= window:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def default_workers() -> int:
    """Decode threads: the cores this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, min(4, n))
