"""The direct chunk writer against zarr: what it writes, zarr reads back."""

import numpy as np
import pytest
import zarr

from lpsdata.chunks import FrameReader, FrameWriter
from lpsdata.store import _create_frame_array


@pytest.fixture
def flow_array(tmp_path):
    g = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    _create_frame_array(g, "flow_cam", (70, 6, 5, 2), "float16")  # chunks of 16 frames, blosc
    return tmp_path / "g.zarr" / "flow_cam"


def test_writes_read_back_with_zarr_and_keep_neighbouring_rows(flow_array):
    rng = np.random.default_rng(0)
    truth = np.zeros((70, 6, 5, 2), np.float16)
    w = FrameWriter(flow_array)
    # episodes of uneven lengths, written out of order: edge chunks are merged, never clobbered
    for start, stop in [(0, 23), (40, 70), (23, 31), (31, 40)]:
        rows = rng.normal(size=(stop - start, 6, 5, 2)).astype(np.float16)
        truth[start:stop] = rows
        w[start:stop] = rows
    np.testing.assert_array_equal(zarr.open_array(str(flow_array), mode="r")[:], truth)
    np.testing.assert_array_equal(FrameReader(flow_array)[0:70], truth)
    # a fresh writer (nothing in memory) merges from the files
    w2 = FrameWriter(flow_array)
    w2[10:12] = np.ones((2, 6, 5, 2), np.float16)
    truth[10:12] = 1
    np.testing.assert_array_equal(zarr.open_array(str(flow_array), mode="r")[:], truth)
    assert not list(flow_array.rglob("*.tmp"))  # temporaries are renamed into place


def test_prepared_rows_encode_whole_chunks_only(flow_array):
    w = FrameWriter(flow_array)
    rows = np.arange(50 * 60, dtype=np.float16).reshape(50, 6, 5, 2)
    p = w.prepare(10, rows)  # frames 10..59: chunks 1 and 2 whole, edges 10..15 and 48..59
    assert sorted(p.whole) == [1, 2]
    assert [(lo, len(r)) for lo, r in p.parts] == [(10, 6), (48, 12)]
    w.write(p, fresh=True)
    got = zarr.open_array(str(flow_array), mode="r")
    np.testing.assert_array_equal(got[10:60], rows)
    assert not got[:10].any() and not got[60:].any()
    with pytest.raises(ValueError, match="shape"):
        w.prepare(60, rows)  # past the end


def test_zstd_meta_array_and_other_layouts_go_through_zarr(tmp_path):
    g = zarr.open_group(str(tmp_path / "m.zarr"), mode="w")
    flags = g.create_array("flags", shape=(3000,), dtype="bool", chunks=(1024,), fill_value=False)  # bytes + zstd
    w = FrameWriter(tmp_path / "m.zarr" / "flags")
    assert w._layout.simple
    for e in (0, 5, 1500, 2999):
        w[e : e + 1] = np.ones(1, bool)
    np.testing.assert_array_equal(np.flatnonzero(flags[:]), [0, 5, 1500, 2999])
    # a layout the module does not write itself (chunked across the frame too): zarr does it
    other = g.create_array("other", shape=(20, 4), dtype="float32", chunks=(8, 2))
    wo = FrameWriter(tmp_path / "m.zarr" / "other")
    assert not wo._layout.simple
    wo[3:17] = np.full((14, 4), 2.5, np.float32)
    assert other[3:17].min() == 2.5 and other[:3].max() == 0 and other[17:].max() == 0
