"""Which JPEG shrink-on-decode rule to use at ingest: error and time of decoding a JPEG at
1/2, 1/4 or 1/8 scale (libjpeg's DCT scaling) and then area-resizing to the store size,
against the reference (a full decode, then an area resize), for the rules "keep at least
``m`` x the store size after the DCT scaling" with ``m`` in 1, 1.5, 2.

    PYTHONPATH=. python benchmarks/jpeg_shrink.py [--repeat 40] [--out benchmarks/results/jpeg_shrink.json]

Inputs (made here): images with a natural-image spectrum (``tests.factories.natural_image``) plus
sharp-edged shapes and a band of fine stripes (where aliasing shows first), encoded as JPEG
quality 90, at the source sizes of the datasets lps reads (RT-1 256x320, 480x640 cameras,
720x1280) and the store sizes in use (84, 128, 224). Error: mean and 99th percentile of the
absolute difference to the reference, in 8-bit levels, over all pixels and channels. Time:
decode + resize per frame, best of ``--repeat`` interleaved rounds (per scale factor), one thread
(``cv2.setNumThreads(1)``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from tests.factories import natural_image

MARGINS = (1.0, 1.5, 2.0)
SOURCES = ((256, 320), (480, 640), (720, 1280))
TARGETS = (84, 128, 224)
REDUCED = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def test_image(h: int, w: int, seed: int) -> np.ndarray:
    """(h, w, 3) uint8: a natural-spectrum image, a few anti-aliased shapes and lines, a stripe band."""
    rng = np.random.default_rng(seed)
    img = natural_image(h, w, seed)
    for _ in range(6):
        c = tuple(int(v) for v in rng.integers(0, 256, 3))
        p = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, p, int(rng.integers(h // 20, h // 5)), c, -1, cv2.LINE_AA)
        q = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.line(img, p, q, c, max(1, h // 160), cv2.LINE_AA)
    period = 3 + int(rng.integers(0, 4))  # pixels per stripe period: above the DCT-scaled Nyquist
    y0 = h // 3
    stripes = ((np.arange(w) // (period // 2 + 1)) % 2 * 255).astype(np.uint8)
    img[y0 : y0 + h // 8] = stripes[None, :, None]
    return img


def factor_for(shape: tuple[int, int], size: tuple[int, int], margin: float) -> int:
    for k in (8, 4, 2):
        if shape[0] // k >= margin * size[0] and shape[1] // k >= margin * size[1]:
            return k
    return 1


def decode_resize(buf: np.ndarray, k: int, size: tuple[int, int]) -> np.ndarray:
    img = cv2.imdecode(buf, REDUCED[k])
    return cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def best_times(bufs: list[np.ndarray], size: tuple[int, int], factors: list[int], repeat: int) -> dict[int, float]:
    """Seconds per frame of decode + resize at each scale factor: the best of ``repeat`` rounds,
    each round timing every factor once in turn (so that a load spike hits them alike)."""
    best = dict.fromkeys(factors, float("inf"))
    for _ in range(repeat):
        for k in factors:
            t0 = time.perf_counter()
            for b in bufs:
                decode_resize(b, k, size)
            best[k] = min(best[k], (time.perf_counter() - t0) / len(bufs))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=40)
    p.add_argument("--images", type=int, default=4, help="images per source size")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/jpeg_shrink.json"))
    args = p.parse_args()
    cv2.setNumThreads(1)
    rows = []
    for shape in SOURCES:
        originals = [test_image(*shape, seed) for seed in range(args.images)]
        bufs = [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 90])[1] for im in originals]
        for t in TARGETS:
            size = (t, t)
            refs = [decode_resize(b, 1, size) for b in bufs]
            # the error JPEG itself leaves at store size: the scale the others are judged on
            jpeg = np.concatenate([np.abs(cv2.resize(im, (t, t), interpolation=cv2.INTER_AREA).astype(np.int16)
                                          - r.astype(np.int16)).ravel() for im, r in zip(originals, refs)])
            # per scale factor: rules that pick the same factor share a timing
            times = best_times(bufs, size, sorted({1, *(factor_for(shape, size, m) for m in MARGINS)}), args.repeat)
            ref_s = times[1]
            for m in MARGINS:
                k = factor_for(shape, size, m)
                outs = [decode_resize(b, k, size) for b in bufs]
                err = np.concatenate([np.abs(o.astype(np.int16) - r.astype(np.int16)).ravel() for o, r in zip(outs, refs)])
                s = times[k]
                rows.append({
                    "source": list(shape), "target": t, "margin": m, "factor": k,
                    "mean_abs_err": round(float(err.mean()), 3), "p99_abs_err": float(np.percentile(err, 99)),
                    "jpeg_q90_mean_abs_err": round(float(jpeg.mean()), 3),
                    "ms_per_frame": round(s * 1000, 3), "full_decode_ms": round(ref_s * 1000, 3),
                    "speedup_vs_full": round(ref_s / s, 2),
                })
                r = rows[-1]
                print(f"{shape[0]}x{shape[1]} -> {t}: margin {m}: 1/{k}  err mean {r['mean_abs_err']:.2f} "
                      f"(jpeg itself {r['jpeg_q90_mean_abs_err']:.2f}) "
                      f"p99 {r['p99_abs_err']:.0f}  {r['ms_per_frame']:.2f} ms (full {r['full_decode_ms']:.2f} ms, "
                      f"x{r['speedup_vs_full']})")
    summary = {}
    for m in MARGINS:
        mine = [r for r in rows if r["margin"] == m]
        summary[str(m)] = {
            "mean_abs_err": round(float(np.mean([r["mean_abs_err"] for r in mine])), 3),
            "worst_p99_abs_err": max(r["p99_abs_err"] for r in mine),
            "mean_speedup_vs_full": round(float(np.mean([r["speedup_vs_full"] for r in mine])), 2),
            "jpeg_q90_mean_abs_err": round(float(np.mean([r["jpeg_q90_mean_abs_err"] for r in mine])), 3),
        }
    print(json.dumps(summary, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "jpeg_shrink", "jpeg_quality": 90, "threads": 1,
                                    "summary_by_margin": summary, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
