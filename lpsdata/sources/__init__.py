"""Readers that turn one source format into store episodes (one module per source: rosbag,
video, oxe, robosuite, lerobot), the one driver that appends what they read to a store
(:mod:`lpsdata.sources.ingest`), and the file identities their source ids are built from."""

from __future__ import annotations

import hashlib
from pathlib import Path


def content_digest(path: str | Path, length: int = 16) -> str:
    """Hex sha256 of a file's bytes (the first ``length`` digits): two files with the same name
    and different contents get different source ids, the same file the same ones wherever it
    lies. Costs one read of the file (about 1 GB/s), small beside decoding it."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 22):
            h.update(block)
    return h.hexdigest()[:length]


def path_and_size(path: str | Path) -> str:
    """``<absolute path>@<bytes>`` of a file, or of a directory (a ROS2 bag: the sum of its
    files): the identity of a large recording without reading it whole."""
    p = Path(path).resolve()
    size = p.stat().st_size if p.is_file() else sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return f"{p}@{size}"
