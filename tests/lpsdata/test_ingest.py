"""The ingest driver on its own, with a toy reader (no source format): episodes appended, the
report's counts, resumption without decoding, bad units, streaming errors, a spec known late."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lpsdata.errors import LpsError
from lpsdata.sources.ingest import Appender, Reading, ingest
from lpsdata.store import Store
from tests.factories import make_episode, make_spec

SPEC = make_spec("toy", image_size=8, action_dim=2)
UNITS = {"a.toy": [(0, 3), (1, 4)], "b.toy": [(2, 5)], "bad.toy": None}
"""unit -> [(episode index, length)]; None: a unit that does not read."""


class ToyReader:
    """A source whose units are names: it records which episodes it decoded."""

    def __init__(self, units: dict, spec=SPEC, fail_after: int | None = None, late_spec: bool = False):
        self.units, self.spec, self.fail_after, self.late_spec = units, spec, fail_after, late_spec
        self.decoded: list[str] = []

    def __call__(self, unit: str, stored: frozenset[str]) -> Reading:
        episodes = self.units[unit]
        if episodes is None:
            raise LpsError(f"{unit}: corrupt toy file")
        reading = Reading(None if self.late_spec else self.spec, (), notes=[f"{len(episodes)} episode(s)"])

        def items():
            for index, length in episodes:
                sid = f"{self.spec.name}-{index}"
                if sid in stored:
                    yield sid
                    continue
                if self.fail_after is not None and len(self.decoded) >= self.fail_after:
                    raise LpsError(f"{unit}: episode {index} is damaged")
                self.decoded.append(sid)
                reading.decoded += length
                reading.spec = self.spec
                yield make_episode(self.spec, length, index=index)

        reading.episodes = items()
        return reading


def _ids(store: Path) -> list[str]:
    with Store.open(store) as s:
        return [s["toy"].episode_meta(i)["source_id"] for i in range(s["toy"].num_episodes)]


@pytest.mark.parametrize("background", [True, False])
def test_driver_appends_counts_and_resumes_without_decoding(tmp_path, background):
    store = tmp_path / "s.zarr"
    reader = ToyReader(UNITS)
    r = ingest(store, "toy", list(UNITS), reader, skip_bad=True, background=background)
    assert (r.episodes_added, r.frames_added, r.episodes_existing, r.decoded) == (3, 12, 0, 12)
    assert r.files_ok == ["a.toy", "b.toy"] and r.skipped == [("bad.toy", "corrupt toy file")]
    assert r.notes == ["a.toy: 2 episode(s)", "b.toy: 1 episode(s)"]
    assert "toy: 2 file(s) ingested, 3 episode(s) added (12 frames), 0 already in the store" in r.summary()
    assert "skipped 1 file(s):\n  bad.toy: corrupt toy file" in r.summary()
    assert _ids(store) == ["toy-0", "toy-1", "toy-2"]
    with Store.open(store) as s:
        ds = s["toy"]
        assert ds.attrs["stats_frames"] == 12  # statistics computed at the end
        np.testing.assert_array_equal(ds.episode(1)["action"][:, 0], [1000, 1001, 1002, 1003])

    again = ToyReader({**UNITS, "c.toy": [(3, 2)]})
    r = ingest(store, "toy", [*UNITS, "c.toy"], again, skip_bad=True, background=background)
    assert again.decoded == ["toy-3"]  # stored episodes are skipped unread
    assert (r.episodes_added, r.episodes_existing, r.frames_added) == (1, 3, 2)
    assert _ids(store) == ["toy-0", "toy-1", "toy-2", "toy-3"]


def test_bad_units_are_an_error_after_the_good_ones_and_none_reading_writes_nothing(tmp_path):
    store = tmp_path / "s.zarr"
    with pytest.raises(LpsError, match=r"1 of 3 file\(s\) could not be ingested: bad.toy: corrupt toy file .*--skip-bad"):
        ingest(store, "toy", list(UNITS), ToyReader(UNITS))
    assert _ids(store) == ["toy-0", "toy-1", "toy-2"]  # the good ones are kept: a re-run resumes

    empty = tmp_path / "t.zarr"
    with pytest.raises(LpsError, match=r"^bad.toy: corrupt toy file$"):  # a single unit: its own message
        ingest(empty, "toy", ["bad.toy"], ToyReader(UNITS))
    with pytest.raises(LpsError, match=r"none of 2 files could be ingested: bad.toy: corrupt toy file; bad.toy"):
        ingest(empty, "toy", ["bad.toy", "bad.toy"], ToyReader(UNITS))
    assert not empty.exists()


def test_a_unit_whose_spec_does_not_match_is_skipped_whole(tmp_path):
    store = tmp_path / "s.zarr"
    other = make_spec("toy", image_size=8, action_dim=3)
    readers = {"a.toy": ToyReader(UNITS), "wide.toy": ToyReader({"wide.toy": [(7, 3)]}, spec=other)}
    r = ingest(store, "toy", ["a.toy", "wide.toy"], lambda u, stored: readers[u](u, stored), skip_bad=True)
    assert r.episodes_added == 2 and r.skipped[0][0] == "wide.toy"
    assert r.skipped[0][1].startswith("does not match dataset 'toy': array shapes")
    assert readers["wide.toy"].decoded == []
    with pytest.raises(LpsError, match="dataset 'toy' exists with other settings"):
        ingest(store, "toy", ["wide.toy"], lambda u, stored: readers[u](u, stored))
    assert _ids(store) == ["toy-0", "toy-1"]


def test_error_while_streaming_stops_and_keeps_what_was_committed(tmp_path):
    store = tmp_path / "s.zarr"
    units = {"stream": [(0, 3), (1, 3), (2, 3)]}
    with pytest.raises(LpsError, match="stream: episode 2 is damaged"):
        ingest(store, "toy", ["stream"], ToyReader(units, fail_after=2, late_spec=True), unit="dataset")
    assert _ids(store) == ["toy-0", "toy-1"]  # the queued episodes were committed before the error
    reader = ToyReader(units, late_spec=True)  # the spec is known only once an episode is decoded
    r = ingest(store, "toy", ["stream"], reader, unit="dataset")
    assert reader.decoded == ["toy-2"] and (r.episodes_added, r.episodes_existing) == (1, 2)
    assert r.summary().startswith("toy: 1 episode(s) added (3 frames), 2 already in the store")


def test_appender_commits_in_batches(tmp_path, monkeypatch):
    monkeypatch.setattr(Appender, "BATCH_FRAMES", 7)
    store = tmp_path / "s.zarr"
    commits = []
    real = Store.create_dataset

    def create(self, spec, exist_ok=True):
        ds = real(self, spec, exist_ok)
        append = ds.append_episodes
        ds.append_episodes = lambda eps: commits.append(len(eps)) or append(eps)
        return ds

    monkeypatch.setattr(Store, "create_dataset", create)
    units = {"u": [(i, 3) for i in range(5)]}
    r = ingest(store, "toy", ["u"], ToyReader(units))
    assert commits == [3, 2] and r.episodes_added == 5  # 9 >= 7 frames, then the rest at the end
