"""Pictures and videos: H.264 mp4 (PyAV), captioned evaluation frames, readable labels, the
open-loop prediction figure."""

from __future__ import annotations

import av
import numpy as np
import pytest

from lpsdata import viz
from lpsdata.errors import LpsError


def decode(path) -> tuple[str, str, list[np.ndarray]]:
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        codec, pix = s.codec_context.name, s.codec_context.pix_fmt
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
    return codec, pix, frames


def gradient_frames(t: int, h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([np.stack([(xx * 5 + 20 * i) % 256, (yy * 7) % 256, np.full_like(xx, 128)], -1) for i in range(t)]).astype(np.uint8)


def test_mp4_is_h264_yuv420p_even_sized_and_faithful(tmp_path):
    frames = gradient_frames(8, 33, 47)  # odd sizes: padded to even
    path = viz.write_video(frames, tmp_path / "v.mp4", fps=20)
    codec, pix, out = decode(path)
    assert codec == "h264" and pix == "yuv420p"
    assert len(out) == 8 and out[0].shape == (34, 48, 3)
    err = np.abs(out[3][:33, :47].astype(int) - frames[3].astype(int)).mean()
    assert err < 4.0, err  # within codec error
    assert out[3][33:].mean() < 40 and out[3][:, 47:].mean() < 40  # the padding is black (4:2:0 chroma bleeds a little)
    assert not list(tmp_path.glob(".*tmp*"))


def test_video_frames_stream_from_an_iterator_and_a_bad_frame_writes_nothing(tmp_path):
    path = viz.write_video((f for f in gradient_frames(5, 16, 16)), tmp_path / "g.mp4", fps=10)
    assert len(decode(path)[2]) == 5
    bad = [np.zeros((16, 16, 3), np.uint8), np.zeros((16, 18, 3), np.uint8)]
    with pytest.raises(ValueError, match="one shape"):
        viz.write_video(iter(bad), tmp_path / "bad.mp4", fps=10)
    assert not (tmp_path / "bad.mp4").exists() and not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(LpsError, match="no frames"):
        viz.write_video(iter([]), tmp_path / "none.mp4")
    codec, _, out = decode(viz.write_video(gradient_frames(3, 16, 16), tmp_path / "m.avi", fps=10))
    assert codec == "mjpeg" and len(out) == 3


def test_caption_frame_enlarges_to_256_and_keeps_one_size_per_video():
    cams = np.zeros((48, 96, 3), np.uint8)  # two 48 px cameras side by side
    scores = np.array([0.1, 0.9, 0.4, 0.2])
    with_plan = viz.caption_frame(cams, ["lps seed 0", "step 3/400", "plan 1/4: value 0.900"], scores=scores, chosen=1)
    before = viz.caption_frame(cams, ["lps seed 0", "step 0/400"], score_strip=True)
    assert with_plan.shape == before.shape
    band = with_plan.shape[0] - 288
    assert with_plan.shape[1] == 576 and band > 3 * viz.CAPTION_LINE  # 48 px * 6 >= 256, under the text band
    top = with_plan[:band]
    assert (top.max(-1) > 200).sum() > 100  # white text drawn on the dark band
    yellow = (top[..., 0] > 200) & (top[..., 1] > 150) & (top[..., 2] < 80)
    xs = np.nonzero(yellow.any(0))[0]
    assert len(xs) and xs.min() >= 6 + 8 and xs.max() < 6 + 16  # the chosen plan's bar, the 2nd of 4
    bc = viz.caption_frame(cams, ["bc seed 0", "step 3/400"])
    assert bc.shape[0] < with_plan.shape[0]  # no plans: no bar strip


@pytest.mark.parametrize("background", [255, 0])
def test_labels_are_readable_on_light_and_dark_cells(background):
    tile = np.full((40, 60, 3), background, np.uint8)
    viz.put_label(tile, "0->1", (3, 12))
    region = tile[:14, :40].max(-1)
    assert (region > 200).sum() > 10 and (region < 110).sum() > 10  # light text on a dark band


def test_open_loop_figure_rows_and_error_row():
    rng = np.random.default_rng(0)
    ctx = rng.integers(0, 255, (5, 16, 16, 3), dtype=np.uint8)
    truth = rng.integers(0, 255, (4, 16, 16, 3), dtype=np.uint8)
    exact = viz.open_loop_figure(ctx, truth, truth.copy(), "ep 0")
    wrong = viz.open_loop_figure(ctx, truth, 255 - truth, "ep 0")
    assert exact.shape == wrong.shape and exact.shape[1] > 9 * 64
    assert exact.shape[0] > 3 * 64  # three rows of 64 px tiles (16 px enlarged 4x), a title and a header
    # the error row is the bottom 64 px: black-ish when exact, bright when wrong
    tile = slice(exact.shape[0] - 64, exact.shape[0] - 20), slice(exact.shape[1] - 60, exact.shape[1] - 4)
    assert exact[tile].mean() < 20 and wrong[tile].mean() > 100
    assert np.array_equal(viz.error_map(truth[0], truth[0]), np.broadcast_to(viz.error_map(truth[0], truth[0])[0, 0], (16, 16, 3)))
