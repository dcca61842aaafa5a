"""TFRecord framing without TensorFlow, plus the two other ways to read TFDS shards.

A ``.tfrecord`` file is a sequence of records, each framed as::

    uint64  length                  little endian
    uint32  masked_crc32c(length)   of the 8 length bytes
    bytes   data[length]
    uint32  masked_crc32c(data)

with ``masked(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8`` (mod 2**32). The reader
below checks both checksums of every record and holds one record in memory at a time, so a
shard of any size streams in bounded memory. ``array_record`` shards (the other TFDS file
format) are read with the ``array_record`` package that tensorflow-datasets installs.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

import google_crc32c

from lpsdata.errors import LpsError

_MASK_DELTA = 0xA282EAD8
_HEADER = struct.Struct("<QI")  # length, masked crc of length
_FOOTER = struct.Struct("<I")  # masked crc of data

READERS = ("python", "tensorflow")


def masked_crc32c(data: bytes | memoryview) -> int:
    """The checksum TFRecord stores: crc32c rotated right by 15 bits plus a constant."""
    crc = google_crc32c.value(bytes(data) if isinstance(data, memoryview) else data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def frame_record(data: bytes) -> bytes:
    """One record in TFRecord framing (header + data + footer)."""
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked_crc32c(length)) + data + _FOOTER.pack(masked_crc32c(data))


def write_tfrecord(path: str | os.PathLike, records: Iterable[bytes]) -> int:
    """Write ``records`` to a ``.tfrecord`` file (atomically: temp file + rename). Returns the
    number of bytes written."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    n = 0
    with open(tmp, "wb") as f:
        for rec in records:
            framed = frame_record(rec)
            f.write(framed)
            n += len(framed)
    os.replace(tmp, path)
    return n


def iter_tfrecord(path: str | os.PathLike, verify: bool = True) -> Iterator[tuple[int, bytes]]:
    """Yield ``(record index, data)`` for every record of a ``.tfrecord`` file.

    Raises :class:`LpsError` naming the file, the record index and the byte offset when a
    record is truncated or a checksum does not match. A record is yielded only after its data
    checksum was verified, so a consumer never sees a corrupt record.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb", buffering=1 << 20) as f:
        index = 0
        offset = 0
        while True:
            header = f.read(_HEADER.size)
            if not header:
                return
            where = f"{path}: record {index} (byte offset {offset})"
            if len(header) < _HEADER.size:
                raise LpsError(f"{where}: truncated shard (incomplete record header)")
            length, length_crc = _HEADER.unpack(header)
            if verify and masked_crc32c(header[:8]) != length_crc:
                raise LpsError(f"{where}: CRC mismatch in the record length (corrupt shard)")
            left = size - offset - _HEADER.size
            if length > left:  # checked before reading: the field may say terabytes
                raise LpsError(f"{where}: corrupt or truncated shard: the record says {length} data bytes, {left} are left in the file")
            data = f.read(length)
            if len(data) < length:
                raise LpsError(f"{where}: truncated shard ({len(data)} of {length} data bytes)")
            footer = f.read(_FOOTER.size)
            if len(footer) < _FOOTER.size:
                raise LpsError(f"{where}: truncated shard (missing the data checksum)")
            if verify and masked_crc32c(data) != _FOOTER.unpack(footer)[0]:
                raise LpsError(f"{where}: CRC mismatch in the record data (corrupt shard)")
            yield index, data
            index += 1
            offset += _HEADER.size + length + _FOOTER.size


def iter_tfrecord_tf(path: str | os.PathLike) -> Iterator[tuple[int, bytes]]:
    """The same records through TensorFlow's reader (only when TensorFlow is installed)."""
    try:
        import tensorflow as tf  # noqa: PLC0415
    except ImportError:
        raise LpsError("--reader tensorflow needs TensorFlow, which is not installed; use --reader python") from None
    index = 0
    try:
        for rec in tf.data.TFRecordDataset(str(path)).as_numpy_iterator():
            yield index, bytes(rec)
            index += 1
    except tf.errors.DataLossError as e:
        raise LpsError(f"{path}: record {index}: corrupt or truncated shard ({e.message})") from None


def iter_array_record(path: str | os.PathLike) -> Iterator[tuple[int, bytes]]:
    """Yield ``(record index, data)`` of an ``array_record`` shard, one record in memory at a
    time (its chunks carry their own checksums, checked by the library)."""
    from array_record.python import array_record_module  # noqa: PLC0415

    try:
        reader = array_record_module.ArrayRecordReader(str(path))
    except Exception as e:  # the C++ layer raises plain RuntimeError/ValueError
        raise LpsError(f"{path}: cannot open array_record shard ({e})") from None
    try:
        n = reader.num_records()
        for i in range(n):
            try:
                (rec,) = reader.read([i])
            except Exception as e:
                raise LpsError(f"{path}: record {i}: corrupt or truncated shard ({e})") from None
            yield i, rec
    finally:
        reader.close()


def iter_shard(path: str | os.PathLike, file_format: str, reader: str = "python") -> Iterator[tuple[int, bytes]]:
    """Records of one TFDS shard: ``file_format`` is ``tfrecord`` or ``array_record``;
    ``reader`` picks the ``.tfrecord`` reader (``python``, or ``tensorflow`` when installed)."""
    if file_format == "array_record":
        return iter_array_record(path)
    if file_format != "tfrecord":
        raise LpsError(f"{path}: unsupported TFDS file format {file_format!r} (expected tfrecord or array_record)")
    if reader == "tensorflow":
        return iter_tfrecord_tf(path)
    if reader != "python":
        raise LpsError(f"unknown reader {reader!r}; expected one of {READERS}")
    return iter_tfrecord(path)
