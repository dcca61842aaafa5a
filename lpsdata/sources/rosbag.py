"""ROS bags -> episodes: where a ROS1 ``.bag``, a ROS2 bag directory (sqlite3 or mcap) or a
bare ``.mcap`` file becomes fixed-rate episodes of a store dataset.

Reading goes through rosbags' ``AnyReader`` (ROS1, ROS2 sqlite3, ROS2 mcap, bare mcap with the
``ros2`` profile); bare mcap files that rosbags refuses (written by other tools: no profile,
no index) are read with the ``mcap`` library and ``mcap_ros2``'s decoder.

One bag is read in two passes, so that only the frames the store keeps are decoded:

1. every message of the chosen topics: its time (header stamp, or log time for messages
   without a header or with a zero stamp), the first image of each image topic (encoding
   check) and every action message (small);
2. the image messages picked by the resampling: decoded, converted to RGB, resized.

Resampling: an episode's time axis is ``start + k / fps`` over the span that every chosen
topic covers; each topic contributes its message nearest in time to each tick. The
distance is the *skew*; its worst case per topic is reported and kept in the episode info.

A bag is decoded whole before anything is written: a bag that fails anywhere (missing
topic, unsupported encoding, corrupt or truncated file) leaves the store unchanged.
"""

from __future__ import annotations

import math
import re
import struct
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lpsdata.errors import LpsError
from lpsdata.sources import path_and_size
from lpsdata.schema import ActionSpace, DatasetSpec, Episode, check_image_size, check_name

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED)
JOINT_STATE = "sensor_msgs/msg/JointState"
ACTION_TYPES = (
    JOINT_STATE,
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseStamped",
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/Float32MultiArray",
)
# Types whose first field is a std_msgs/Header: their stamp is read from the raw bytes in pass 1.
HEADER_TYPES = {IMAGE, COMPRESSED, JOINT_STATE, "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/PoseStamped"}
RGB_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8uc1", "8uc3", "mono16")
DEPTH_ENCODINGS = ("16uc1", "32fc1")
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
# Topic path parts that name an image stream rather than a camera (dropped when deriving names).
_IMAGE_WORDS = {
    "compressed", "compresseddepth", "theora", "image", "image_raw", "image_rect", "image_color",
    "image_rect_color", "image_rect_raw", "image_mono", "raw",
}


def normalize_msgtype(name: str) -> str:
    """``sensor_msgs/Image`` and ``sensor_msgs/msg/Image`` name the same type."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


# --------------------------------------------------------------------------- reading bags
@dataclass
class TopicInfo:
    """One topic of a bag, as ``lps ingest rosbag --list`` prints it."""

    name: str
    msgtype: str
    count: int
    start_ns: int = 0
    end_ns: int = 0

    @property
    def rate_hz(self) -> float:
        """Mean message rate over the topic's own time span (0 with fewer than two messages)."""
        span = (self.end_ns - self.start_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


class BagReader:
    """One bag, whatever its format: ``raw(topics)`` yields ``(topic, log_ns, bytes)`` in log
    time order and ``decode(topic, raw)`` gives the message object (fields as attributes).
    Every failure of the underlying libraries becomes an :class:`LpsError` naming the file."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.exists():
            raise LpsError(f"{self.path}: no such file or directory")
        if self.path.is_file() and self.path.stat().st_size == 0:
            raise LpsError(f"{self.path}: empty file (0 bytes)")
        self.ros1 = self.path.suffix == ".bag"
        self._any = None
        self._mcap_file = None
        try:
            self._open_rosbags()
        except LpsError as err:
            if self.path.suffix != ".mcap" or not self.path.is_file():
                raise
            try:
                self._open_mcap()
            except LpsError:
                raise err from None

    # rosbags: ROS1, ROS2 directories, ros2-profile mcap files
    def _open_rosbags(self) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            # ROS2 bags recorded before Iron carry no message definitions: standard types then come
            # from the Humble type store (sensor_msgs, geometry_msgs, std_msgs)
            default = None if self.ros1 else get_typestore(Stores.ROS2_HUMBLE)
            reader = AnyReader([self.path], default_typestore=default)
            reader.open()
        except Exception as e:  # rosbags raises its own error types and struct/OS errors on damaged files
            raise LpsError(f"{self.path}: cannot read bag, corrupt or not a bag ({type(e).__name__}: {e})") from None
        self._any = reader
        self._conns: dict[str, list[Any]] = {}
        for c in reader.connections:
            self._conns.setdefault(c.topic, []).append(c)
        self.types = {t: normalize_msgtype(cs[0].msgtype) for t, cs in self._conns.items()}
        self.counts = {t: int(sum(c.msgcount for c in cs)) for t, cs in self._conns.items()}
        self._decoders = {t: cs[0].msgtype for t, cs in self._conns.items()}

    # mcap library: bare mcap files from other tools
    def _open_mcap(self) -> None:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        try:
            f = open(self.path, "rb")
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None:
                raise LpsError("no summary section (truncated?)")
            self.types, self.counts, self._mcap_channels = {}, {}, {}
            stats = summary.statistics.channel_message_counts if summary.statistics else None
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                name = normalize_msgtype(schema.name if schema else "")
                # only CDR is decoded (and has its header stamp at a known offset)
                self.types[ch.topic] = name if ch.message_encoding == "cdr" else f"{name} [{ch.message_encoding} encoding]"
                self._mcap_channels[ch.topic] = (schema, ch)
                self.counts[ch.topic] = int(stats.get(cid, 0)) if stats else -1
        except LpsError as e:
            raise LpsError(f"{self.path}: cannot read mcap file ({e})") from None
        except Exception as e:
            raise LpsError(f"{self.path}: cannot read mcap file, corrupt or truncated ({type(e).__name__}: {e})") from None
        self._mcap_file, self._mcap = f, reader
        self._factory = DecoderFactory()
        self._mcap_decoders: dict[str, Callable[[bytes], Any]] = {}
        if any(c < 0 for c in self.counts.values()):  # no statistics record: count by reading
            counts = dict.fromkeys(self.counts, 0)
            for topic, _, _ in self.raw(list(self.counts)):
                counts[topic] += 1
            self.counts = counts

    def raw(self, topics: Sequence[str]) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, log time ns, serialized message)`` of ``topics``, in log-time order."""
        try:
            if self._any is not None:
                conns = [c for t in topics for c in self._conns.get(t, [])]
                for conn, t, raw in self._any.messages(connections=conns):
                    yield conn.topic, int(t), raw
            else:
                for _, ch, msg in self._mcap.iter_messages(topics=list(topics)):
                    yield ch.topic, int(msg.log_time), msg.data
        except LpsError:
            raise
        except Exception as e:
            raise LpsError(f"{self.path}: cannot read bag, corrupt or truncated ({type(e).__name__}: {e})") from None

    def decode(self, topic: str, raw: bytes) -> Any:
        """The deserialized message (attribute access: ``msg.header.stamp.sec``, ``msg.data``)."""
        try:
            if self._any is not None:
                return self._any.deserialize(raw, self._decoders[topic])
            dec = self._mcap_decoders.get(topic)
            if dec is None:
                schema, ch = self._mcap_channels[topic]
                dec = self._factory.decoder_for(ch.message_encoding, schema)
                if dec is None:
                    raise LpsError(f"{self.path}: topic {topic!r}: no decoder for encoding {ch.message_encoding!r}")
                self._mcap_decoders[topic] = dec
            return dec(raw)
        except LpsError:
            raise
        except Exception as e:
            raise LpsError(f"{self.path}: topic {topic!r}: cannot decode a message, corrupt bag ({type(e).__name__}: {e})") from None

    def stamp(self, topic: str, raw: bytes, log_ns: int) -> int:
        """Header stamp (ns) read from the serialized bytes, without deserializing; the log time
        for types without a header or with a zero stamp. ROS1: ``uint32 seq`` then the stamp;
        CDR: a 4-byte encapsulation header (byte 1 odd: little-endian) then the stamp."""
        if self.types.get(topic) not in HEADER_TYPES or len(raw) < 12:
            return log_ns
        if self.ros1:
            sec, nsec = struct.unpack_from("<II", raw, 4)
        else:
            sec, nsec = struct.unpack_from("<iI" if raw[1] & 1 else ">iI", raw, 4)
        ns = int(sec) * 1_000_000_000 + int(nsec)
        return ns if ns > 0 else log_ns

    def close(self) -> None:
        if self._any is not None:
            self._any.close()
            self._any = None
        if self._mcap_file is not None:
            self._mcap_file.close()
            self._mcap_file = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def describe_topics(self) -> str:
        """``/a (sensor_msgs/msg/Image, 20 msgs), ...`` for error messages."""
        return ", ".join(f"{t} ({self.types[t]}, {self.counts[t]} msgs)" for t in sorted(self.types)) or "none"


def list_topics(path: Path) -> list[TopicInfo]:
    """Every topic of a bag with its type, message count and time span (reads the whole bag's
    log times, not its payloads' contents)."""
    with BagReader(path) as r:
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        counts = dict.fromkeys(r.types, 0)
        for topic, t, _ in r.raw(list(r.types)):
            first.setdefault(topic, t)
            last[topic] = t
            counts[topic] += 1
        return [TopicInfo(t, r.types[t], counts[t], first.get(t, 0), last.get(t, 0)) for t in sorted(r.types)]


def format_topics(path: Path, topics: list[TopicInfo]) -> str:
    """A table of topics for the terminal."""
    rows = [("topic", "type", "count", "rate_hz", "span_s")]
    for t in topics:
        rows.append((t.name, t.msgtype, str(t.count), f"{t.rate_hz:.2f}", f"{(t.end_ns - t.start_ns) / 1e9:.2f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = [f"{path}: {len(topics)} topics"]
    lines += ["  " + "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    return "\n".join(lines)


def find_bags(path: Path) -> list[Path]:
    """The bags ``path`` names: itself when it is a ``.bag`` / ``.mcap`` / ``.db3`` file or a
    ROS2 bag directory (has ``metadata.yaml``); else every bag found below it, sorted (ROS2
    bag directories are taken whole, never searched inside)."""
    path = Path(path)
    if not path.exists():
        raise LpsError(f"{path}: no such file or directory")
    if path.is_file() or (path / "metadata.yaml").is_file():
        return [path]
    found: list[Path] = []

    def walk(d: Path) -> None:
        for p in sorted(d.iterdir()):
            if p.is_dir():
                if (p / "metadata.yaml").is_file():
                    found.append(p)
                else:
                    walk(p)
            elif p.suffix in BAG_SUFFIXES:
                found.append(p)

    walk(path)
    if not found:
        raise LpsError(f"{path}: no bags in this directory (looked for *.bag, *.mcap, *.db3 and ROS2 bag directories)")
    return found


# --------------------------------------------------------------------------- messages -> arrays
def jpeg_shrink(shape: tuple[int, ...], size: tuple[int, int]) -> int:
    """Largest factor in (8, 4, 2) by which libjpeg may decode a ``shape`` frame (DCT scaling,
    much cheaper than a full decode) and still be at least ``size``; 1 when none fits."""
    for k in (8, 4, 2):
        if shape[0] // k >= size[0] and shape[1] // k >= size[1]:
            return k
    return 1


_REDUCED = {2: "IMREAD_REDUCED_COLOR_2", 4: "IMREAD_REDUCED_COLOR_4", 8: "IMREAD_REDUCED_COLOR_8"}


def decode_image(
    msg: Any, msgtype: str, where: str, size: tuple[int, int] | None = None, shrink: int = 1
) -> tuple[str, np.ndarray]:
    """``("rgb", (H, W, 3) uint8)`` or ``("depth", (H, W) uint16 millimetres)`` from a
    ``sensor_msgs/Image`` or ``CompressedImage``; resized to ``size = (H, W)`` when given
    (area for colour, nearest for depth: interpolated depth invents surfaces). ``shrink``
    lets JPEG payloads decode at 1/2, 1/4 or 1/8 resolution first (see :func:`jpeg_shrink`).
    Colour order is converted after resizing: a full-size channel flip costs more than the
    resize. Raises :class:`LpsError` naming ``where`` on an unsupported encoding or bad data."""
    import cv2

    from lpsdata.imaging import resize_frames, to_rgb

    def finish(kind: str, px: np.ndarray, encoding: str) -> tuple[str, np.ndarray]:
        if kind == "depth":
            if size is not None and px.shape[:2] != tuple(size):
                px = cv2.resize(px, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
            return kind, px
        if size is not None:
            px = resize_frames(px if px.ndim == 3 else px[..., None], size)
        return kind, np.ascontiguousarray(to_rgb(px, encoding))

    if msgtype == COMPRESSED:
        fmt = str(msg.format).lower()
        buf = np.frombuffer(msg.data, np.uint8)
        if "compresseddepth" in fmt:
            if "32fc1" in fmt:
                raise LpsError(f"{where}: unsupported encoding {msg.format!r} (compressedDepth 32FC1; use 16UC1)")
            img = cv2.imdecode(buf[12:], cv2.IMREAD_UNCHANGED)  # 12-byte compressedDepth config header
            if img is None or img.dtype != np.uint16:
                raise LpsError(f"{where}: cannot decode compressedDepth frame (corrupt data)")
            return finish("depth", img, "")
        is_jpeg = buf[:2].tobytes() == b"\xff\xd8"
        flag = getattr(cv2, _REDUCED[shrink]) if is_jpeg and shrink in _REDUCED else cv2.IMREAD_COLOR
        img = cv2.imdecode(buf, flag)
        if img is None:
            raise LpsError(f"{where}: cannot decode compressed frame of format {msg.format!r} (corrupt or unsupported)")
        return finish("rgb", img, "bgr8")
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(msg.data, np.uint8)
    if enc not in RGB_ENCODINGS and enc not in DEPTH_ENCODINGS:
        raise LpsError(
            f"{where}: unsupported encoding {msg.encoding!r} "
            f"(supported: {', '.join(RGB_ENCODINGS + DEPTH_ENCODINGS)})"
        )
    itemsize = 4 if enc == "32fc1" else 2 if enc in ("16uc1", "mono16") else 1
    channels = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4}.get(enc, 1)
    row = w * channels * itemsize
    if h <= 0 or w <= 0 or step < row or buf.size < h * step:
        raise LpsError(f"{where}: image data of {buf.size} bytes does not fit {h}x{w} {msg.encoding} (step {step})")
    rows = buf[: h * step].reshape(h, step)[:, :row]
    if itemsize == 1:
        px = rows.reshape(h, w, channels)
        return finish("rgb", px, {"8uc1": "mono8", "8uc3": "bgr8"}.get(enc, enc))
    order = ">" if int(msg.is_bigendian) else "<"
    if enc == "32fc1":
        metres = np.ascontiguousarray(rows).view(order + "f4").reshape(h, w)
        mm = np.nan_to_num(metres * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
        return finish("depth", np.clip(mm, 0, 65535).astype(np.uint16), "")
    px = np.ascontiguousarray(rows).view(order + "u2").reshape(h, w).astype(np.uint16)
    if enc == "mono16":
        return finish("rgb", (px >> 8).astype(np.uint8)[..., None], "mono8")
    return finish("depth", px, "")


def action_of(msg: Any, msgtype: str, field_name: str) -> tuple[np.ndarray, list[str]]:
    """``(vector float64, names)`` of one action message: JointState ``position`` /
    ``velocity`` / ``effort``, Twist ``[vx vy vz wx wy wz]``, Pose ``[x y z qx qy qz qw]``,
    Float*MultiArray ``data``."""
    if msgtype == JOINT_STATE:
        return np.asarray(getattr(msg, field_name), np.float64), [str(n) for n in msg.name]
    if msgtype.startswith("geometry_msgs/msg/Twist"):
        tw = msg.twist if msgtype.endswith("Stamped") else msg
        v = [tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z]
        return np.asarray(v, np.float64), ["vx", "vy", "vz", "wx", "wy", "wz"]
    if msgtype.startswith("geometry_msgs/msg/Pose"):
        p = msg.pose if msgtype.endswith("Stamped") else msg
        v = [p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
        return np.asarray(v, np.float64), ["x", "y", "z", "qx", "qy", "qz", "qw"]
    data = np.asarray(msg.data, np.float64).reshape(-1)
    return data, [f"a{i}" for i in range(len(data))]


def action_kind(msgtype: str, field_name: str) -> str:
    if msgtype == JOINT_STATE:
        return {"position": "joint_position", "velocity": "joint_velocity"}.get(field_name, "raw")
    if msgtype.startswith("geometry_msgs/msg/Twist"):
        return "twist"
    if msgtype.startswith("geometry_msgs/msg/Pose"):
        return "eef_pose"
    return "raw"


def camera_name_from_topic(topic: str) -> str:
    """A store camera name from an image topic: the topic's path parts without the words that
    name an image stream (``image_raw``, ``compressed``, ``image_rect_color``, ...), joined by
    ``_``, other characters than ``[A-Za-z0-9_.-]`` replaced by ``_``.
    ``/cam_wrist/image_raw/compressed`` -> ``cam_wrist``; ``/camera/color/image_raw`` ->
    ``camera_color``; a topic of image words only (``/image_raw``) -> ``image_raw``."""
    parts = [p for p in topic.split("/") if p]
    kept = [p for p in parts if p.lower() not in _IMAGE_WORDS] or parts[-1:] or ["camera"]
    name = re.sub(r"[^A-Za-z0-9_.\-]", "_", "_".join(kept))
    name = re.sub(r"^[^A-Za-z0-9]+", "", name) or "camera"
    return name


def parse_episode_split(text: str) -> float | None:
    """``bag`` -> None (one episode per bag); ``gap:SECONDS`` -> the gap that starts a new episode."""
    if text == "bag":
        return None
    m = re.fullmatch(r"gap:([0-9]*\.?[0-9]+)", text)
    if not m or float(m.group(1)) <= 0:
        raise LpsError(f"--episode-split {text!r}: expected 'bag' or 'gap:SECONDS' with SECONDS > 0 (e.g. gap:0.5)")
    return float(m.group(1))


def resample_indices(stamps: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest message per tick. ``stamps`` (M,) int64 sorted, ``grid`` (T,) int64 ->
    ``(index (T,) into stamps, skew (T,) ns)``; ties go to the earlier message."""
    pos = np.searchsorted(stamps, grid)
    lo = np.clip(pos - 1, 0, len(stamps) - 1)
    hi = np.clip(pos, 0, len(stamps) - 1)
    take_hi = np.abs(stamps[hi] - grid) < np.abs(grid - stamps[lo])
    idx = np.where(take_hi, hi, lo)
    return idx, np.abs(stamps[idx] - grid)


def estimate_fps(stamps: np.ndarray) -> float:
    """Frame rate from a topic's median message interval; rounded to an integer when within 2%
    of one (a 29.98 Hz camera gives 30), else to two decimals."""
    if len(stamps) < 2:
        raise LpsError("cannot estimate the frame rate from fewer than two images: pass --fps")
    dt = float(np.median(np.diff(np.sort(stamps)))) / 1e9
    if dt <= 0:
        raise LpsError("image timestamps do not increase: pass --fps")
    fps = 1.0 / dt
    return float(round(fps)) if abs(fps - round(fps)) <= 0.02 * fps and round(fps) > 0 else round(fps, 2)


def map_ordered(fn: Callable[[Any], Any], items: Iterator[Any], workers: int, window: int = 32) -> Iterator[Any]:
    """``fn`` over ``items`` in a thread pool, results in input order, at most ``window`` items in
    flight (bounded memory). Worth it because OpenCV's decode and resize release the GIL;
    ``workers <= 1`` runs inline."""
    if workers <= 1:
        yield from map(fn, items)
        return
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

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
    import os

    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, min(4, n))


# --------------------------------------------------------------------------- one bag -> episodes
@dataclass
class RosbagConfig:
    """How a bag becomes episodes (the options of ``lps ingest rosbag``)."""

    image_topics: list[str]
    """Image topics (``sensor_msgs/Image`` or ``CompressedImage``), one camera each; the first
    colour topic is the reference of ``gap:`` episode splits."""
    camera_names: list[str] | None = None
    """Store camera name per image topic; default: derived by :func:`camera_name_from_topic`."""
    action_topic: str | None = None
    """Optional JointState / Twist(Stamped) / Pose(Stamped) / Float*MultiArray topic."""
    action_field: str = "position"
    """JointState field used as the action: ``position``, ``velocity`` or ``effort``."""
    fps: float | None = None
    """Stored frame rate; default: the first image topic's rate."""
    episode_split: str = "bag"
    """``bag`` (one episode per bag) or ``gap:SECONDS``."""
    image_size: tuple[int, int] = (84, 84)
    depth: str = "ignore"
    """Depth image topics (16UC1, 32FC1): ``ignore`` or ``store`` (as ``depth_<camera>`` uint16 mm)."""
    clock: str = "header"
    """``header``: header stamps (log time where absent or zero); ``log``: bag log times."""
    min_frames: int = 2
    """Episodes shorter than this are dropped (and reported)."""
    workers: int = field(default_factory=default_workers)
    """Threads decoding and resizing images (1: no threads)."""

    def __post_init__(self) -> None:
        if not self.image_topics:
            raise LpsError("give at least one --image-topic (lps ingest rosbag PATH --list shows the topics)")
        if len(set(self.image_topics)) != len(self.image_topics):
            raise LpsError(f"--image-topic given twice: {self.image_topics}")
        if self.camera_names is not None and len(self.camera_names) != len(self.image_topics):
            raise LpsError(f"--camera-names: {len(self.camera_names)} names for {len(self.image_topics)} image topics")
        names = self.camera_names or [camera_name_from_topic(t) for t in self.image_topics]
        for n in names:
            check_name("camera", n)
        if len(set(names)) != len(names):
            raise LpsError(f"image topics {self.image_topics} give the same camera name twice ({names}): pass --camera-names")
        self.camera_names = names
        if self.action_field not in ("position", "velocity", "effort"):
            raise LpsError(f"--action-field {self.action_field!r}: expected position, velocity or effort")
        if self.depth not in ("ignore", "store"):
            raise LpsError(f"--depth {self.depth!r}: expected ignore or store")
        if self.clock not in ("header", "log"):
            raise LpsError(f"--clock {self.clock!r}: expected header or log")
        if self.fps is not None and not (self.fps > 0 and math.isfinite(self.fps)):
            raise LpsError(f"--fps {self.fps}: must be a positive number")
        self.split_gap = parse_episode_split(self.episode_split)


@dataclass
class BagEpisodes:
    """What one bag gave: episodes ready to append plus what the dataset spec needs."""

    path: Path
    episodes: list[Episode]
    cameras: list[str]
    depth_cameras: list[str]
    action_space: ActionSpace | None
    fps: float
    notes: list[str] = field(default_factory=list)
    worst_skew_s: float = 0.0
    decoded: int = 0
    """Image messages decoded (pass 2)."""


def read_bag(path: Path, cfg: RosbagConfig, progress: bool = False) -> BagEpisodes:
    """Read one bag into episodes (nothing is written). Raises :class:`LpsError` naming the file
    and the topic on a missing topic, an unsupported type or encoding, or a damaged bag.

    Episode contract: ``images[cam]`` (T, H, W, 3) uint8 RGB at ``cfg.image_size``;
    ``action`` (T, A) float32 when an action topic is given; ``extras["depth_<cam>"]``
    (T, H, W) uint16 with ``depth="store"``; ``info`` = file, segment, start/end (ns and s
    from the bag start), per-topic worst skew (s).
    """
    from tqdm import tqdm

    path = Path(path)
    with BagReader(path) as bag:
        topics = list(cfg.image_topics) + ([cfg.action_topic] if cfg.action_topic else [])
        for t in topics:
            if t not in bag.types:
                raise LpsError(f"{path}: no topic {t!r}; available topics: {bag.describe_topics()}")
        for t in cfg.image_topics:
            if bag.types[t] not in IMAGE_TYPES:
                raise LpsError(f"{path}: topic {t!r} has type {bag.types[t]}, expected sensor_msgs/msg/Image or CompressedImage")
        if cfg.action_topic and bag.types[cfg.action_topic] not in ACTION_TYPES:
            raise LpsError(
                f"{path}: action topic {cfg.action_topic!r} has type {bag.types[cfg.action_topic]}, "
                f"expected one of {', '.join(ACTION_TYPES)}"
            )

        # pass 1: times of every message, first image per topic, all actions
        stamps: dict[str, list[int]] = {t: [] for t in topics}
        kinds: dict[str, str] = {}
        shrink: dict[str, int] = {}
        act_vals: list[np.ndarray] = []
        act_names: list[str] | None = None
        total = sum(max(bag.counts.get(t, 0), 0) for t in topics)
        bar = tqdm(total=total, desc=f"scan {path.name}", unit="msg", disable=not progress, leave=False)
        for topic, log_ns, raw in bag.raw(topics):
            bar.update(1)
            stamps[topic].append(log_ns if cfg.clock == "log" else bag.stamp(topic, raw, log_ns))
            if topic == cfg.action_topic:
                msg = bag.decode(topic, raw)
                vec, names = action_of(msg, bag.types[topic], cfg.action_field)
                if act_names is None:
                    act_names = names
                elif names != act_names:
                    if sorted(names) != sorted(act_names) or len(vec) != len(names):
                        raise LpsError(
                            f"{path}: action topic {topic!r}: message {len(act_vals)} has names {names}, "
                            f"the first had {act_names}"
                        )
                    vec = vec[[names.index(n) for n in act_names]]  # same joints, other order
                if len(vec) != len(act_names):
                    raise LpsError(
                        f"{path}: action topic {topic!r}: message {len(act_vals)} has {len(vec)} "
                        f"{cfg.action_field} values for {len(act_names)} names"
                    )
                act_vals.append(vec)
            elif topic not in kinds:
                kinds[topic], first = decode_image(bag.decode(topic, raw), bag.types[topic], f"{path}: topic {topic!r}")
                shrink[topic] = jpeg_shrink(first.shape, cfg.image_size)
        bar.close()
        for t in topics:
            if not stamps[t]:
                raise LpsError(f"{path}: topic {t!r} has no messages")

        notes: list[str] = []
        cam_of = dict(zip(cfg.image_topics, cfg.camera_names or []))
        rgb_topics = [t for t in cfg.image_topics if kinds[t] == "rgb"]
        depth_topics = [t for t in cfg.image_topics if kinds[t] == "depth"]
        if depth_topics and cfg.depth == "ignore":
            notes.append(f"depth topics ignored (use --depth store to keep them): {', '.join(depth_topics)}")
            depth_topics = []
        if not rgb_topics:
            raise LpsError(f"{path}: none of the image topics {cfg.image_topics} holds colour images (only depth)")
        used = rgb_topics + depth_topics + ([cfg.action_topic] if cfg.action_topic else [])

        # sorted times per topic, and the message index (in bag order) of each sorted entry
        order = {t: np.argsort(np.asarray(stamps[t], np.int64), kind="stable") for t in used}
        sorted_t = {t: np.asarray(stamps[t], np.int64)[order[t]] for t in used}
        fps = cfg.fps or estimate_fps(sorted_t[rgb_topics[0]])
        period = 1e9 / fps

        # episode segments from the reference topic
        ref = sorted_t[rgb_topics[0]]
        if cfg.split_gap is None:
            bounds = [(int(ref[0]), int(ref[-1]))]
        else:
            cuts = np.nonzero(np.diff(ref) > cfg.split_gap * 1e9)[0]
            starts = np.r_[0, cuts + 1]
            ends = np.r_[cuts, len(ref) - 1]
            bounds = [(int(ref[a]), int(ref[b])) for a, b in zip(starts, ends)]

        bag_start = int(min(s[0] for s in sorted_t.values()))
        plans = []
        worst = 0.0
        for k, (a, b) in enumerate(bounds):
            lo, hi = a - period / 2, b + period / 2
            sel = {t: np.nonzero((sorted_t[t] >= lo) & (sorted_t[t] <= hi))[0] for t in used}
            empty = [t for t in used if len(sel[t]) == 0]
            if empty:
                notes.append(f"segment {k} ({(a - bag_start) / 1e9:.2f}-{(b - bag_start) / 1e9:.2f} s) skipped: no messages on {', '.join(empty)}")
                continue
            start = max(int(sorted_t[t][sel[t][0]]) for t in used)
            end = min(int(sorted_t[t][sel[t][-1]]) for t in used)
            n = int(math.floor((end - start) / period + 1e-6)) + 1 if end >= start else 0
            if n < cfg.min_frames:
                notes.append(f"segment {k} ({(a - bag_start) / 1e9:.2f}-{(b - bag_start) / 1e9:.2f} s) skipped: {n} frames < {cfg.min_frames}")
                continue
            grid = start + np.round(np.arange(n) * period).astype(np.int64)
            picks, skews = {}, {}
            for t in used:
                sub = sel[t]
                idx, skew = resample_indices(sorted_t[t][sub], grid)
                picks[t] = order[t][sub[idx]]  # message index in bag order
                skews[t] = float(skew.max()) / 1e9
            worst = max(worst, max(skews.values()))
            late = [f"{t} {v * 1000:.0f} ms" for t, v in skews.items() if v > period / 1e9]
            if late:
                notes.append(f"segment {k}: worst skew over one frame period ({period / 1e6:.0f} ms), "
                             f"messages missing? {', '.join(late)}")
            plans.append((k, a, b, grid, picks, skews))
        if not plans:
            raise LpsError(f"{path}: no episode of at least {cfg.min_frames} frames: " + "; ".join(notes))

        # pass 2: decode only the picked images
        needed = {t: set() for t in rgb_topics + depth_topics}
        for _, _, _, _, picks, _ in plans:
            for t in needed:
                needed[t].update(int(i) for i in picks[t])
        frames: dict[str, dict[int, np.ndarray]] = {t: {} for t in needed}
        seen = dict.fromkeys(needed, -1)
        h, w = cfg.image_size
        bar = tqdm(total=sum(len(v) for v in needed.values()), desc=f"decode {path.name}", unit="frame",
                   disable=not progress, leave=False)
        remaining = sum(len(v) for v in needed.values())

        def picked() -> Iterator[tuple[str, int, Any]]:
            nonlocal remaining
            for topic, _, raw in bag.raw(list(needed)):
                seen[topic] += 1
                if seen[topic] in needed[topic]:
                    yield topic, seen[topic], bag.decode(topic, raw)  # deserializing holds the GIL: main thread
                    remaining -= 1
                    if remaining == 0:
                        return

        def decode(item: tuple[str, int, Any]) -> tuple[str, int, str, np.ndarray]:
            topic, i, msg = item
            kind, img = decode_image(msg, bag.types[topic], f"{path}: topic {topic!r} message {i}",
                                     size=(h, w), shrink=shrink[topic])
            return topic, i, kind, img

        for topic, i, kind, img in map_ordered(decode, picked(), cfg.workers):
            if kind != kinds[topic]:
                raise LpsError(f"{path}: topic {topic!r} message {i} is {kind}, the first message was {kinds[topic]}")
            frames[topic][i] = img
            bar.update(1)
        bar.close()
        missing = [t for t in needed if len(frames[t]) != len(needed[t])]
        if missing:
            raise LpsError(f"{path}: bag ended early on the second read of {', '.join(missing)} (truncated?)")

        act_arr = np.stack(act_vals).astype(np.float32) if cfg.action_topic else None
        if act_arr is not None and not np.all(np.isfinite(act_arr)):
            bad = np.argwhere(~np.isfinite(act_arr))[0]
            raise LpsError(f"{path}: action topic {cfg.action_topic!r} message {bad[0]} holds NaN or inf")
        action_space = None
        if cfg.action_topic:
            mt = bag.types[cfg.action_topic]
            action_space = ActionSpace(len(act_names or []), list(act_names or []), action_kind(mt, cfg.action_field))
            if action_space.dim == 0:
                raise LpsError(f"{path}: action topic {cfg.action_topic!r} has empty {cfg.action_field} vectors")

        episodes = []
        resolved = str(path.resolve())
        identity = path_and_size(path)
        for k, a, b, grid, picks, skews in plans:
            images = {cam_of[t]: np.stack([frames[t][int(i)] for i in picks[t]]) for t in rgb_topics}
            extras = {f"depth_{cam_of[t]}": np.stack([frames[t][int(i)] for i in picks[t]]) for t in depth_topics}
            info = {
                "source": "rosbag",
                "file": resolved,
                "segment": k,
                "start_ns": int(grid[0]),
                "end_ns": int(grid[-1]),
                "start_s": (int(grid[0]) - bag_start) / 1e9,
                "end_s": (int(grid[-1]) - bag_start) / 1e9,
                "fps": fps,
                "clock": cfg.clock,
                "topics": {cam_of[t]: t for t in rgb_topics + depth_topics},
                "action_topic": cfg.action_topic,
                "worst_skew_s": skews,
            }
            episodes.append(Episode(
                # the raw segment bounds do not depend on fps: the same bag gives the same ids;
                # the size tells a bag from another recorded later under the same path
                source_id=f"rosbag:{identity}:{a}-{b}",
                aliases=(f"rosbag:{resolved}:{a}-{b}",),  # the ids of lps before the size was in them
                images=images,
                action=None if act_arr is None else act_arr[picks[cfg.action_topic]],
                extras=extras,
                info=info,
            ))
        return BagEpisodes(
            path=path, episodes=episodes, cameras=[cam_of[t] for t in rgb_topics],
            depth_cameras=[cam_of[t] for t in depth_topics], action_space=action_space, fps=fps,
            notes=notes, worst_skew_s=worst, decoded=sum(len(v) for v in needed.values()),
        )


# --------------------------------------------------------------------------- files -> store
@dataclass
class IngestReport:
    """What an ingest of several files did; printed by the CLI."""

    dataset: str
    files_ok: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    """``(file, reason)`` of every file that was not ingested."""
    episodes_added: int = 0
    episodes_existing: int = 0
    frames_added: int = 0
    decoded: int = 0
    worst_skew_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def summary(self, unit: str = "file") -> str:
        """What the CLI prints. ``unit``: what the ingest's work items are (``file``, or
        ``episode`` for a source whose items are the episodes of one dataset)."""
        files = f"{len(self.files_ok)} file(s) ingested, " if unit == "file" else ""
        lines = [
            f"{self.dataset}: {files}{self.episodes_added} episode(s) added "
            f"({self.frames_added} frames), {self.episodes_existing} already in the store; {self.seconds:.1f} s"
        ]
        if self.worst_skew_s:
            lines.append(f"worst timestamp skew: {self.worst_skew_s * 1000:.1f} ms")
        lines += [f"note: {n}" for n in self.notes]
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)} {unit}(s):")
            lines += [f"  {f}: {why}" for f, why in self.skipped]
        return "\n".join(lines)


def existing_spec(store_path: Path, dataset: str) -> DatasetSpec | None:
    """The spec of ``dataset`` when the store exists and holds it (read-only peek)."""
    from lpsdata.store import Store

    store_path = Path(store_path)
    if not (store_path / "zarr.json").is_file():
        return None
    with Store.open(store_path, mode="r") as s:
        return s[dataset].spec if dataset in s else None


def size_and_rate_defaults(store_path: Path, dataset: str, image_size, cfg) -> None:
    """Fill ``cfg.image_size`` (from ``image_size``, else the existing dataset's, else the
    config's default) and ``cfg.fps`` (the existing dataset's when unset), so that a later
    ingest into the same dataset matches it."""
    old = existing_spec(store_path, dataset)
    if image_size is None:
        image_size = tuple(old.image_size) if old else cfg.image_size
    cfg.image_size = check_image_size(tuple(image_size))
    if cfg.fps is None and old is not None:
        cfg.fps = float(old.fps)


def ingest_file_episodes(
    files: Sequence[Path],
    store_path: Path,
    dataset: str,
    read: Callable[[Path], tuple[list[Episode], DatasetSpec, list[str], float, int]],
    on_first: Callable[[DatasetSpec], None] | None = None,
    skip_bad: bool = False,
    unit: str = "file",
) -> IngestReport:
    """The per-file loop shared by the media sources: ``read(file)`` returns
    ``(episodes, spec, notes, worst_skew_s, decoded)`` or raises :class:`LpsError`; a file that
    fails (or whose spec does not match the dataset) is skipped, the others are appended. The
    store is created at the first file that reads; when no file reads, nothing is written and
    the error is raised (the file's own message for a single file). When some files were
    skipped, the good ones are kept (a re-run resumes) and :class:`LpsError` names the bad
    ones, unless ``skip_bad`` accepts them (the report lists them)."""
    from lpsdata.stats import compute_stats
    from lpsdata.store import Store

    t0 = time.perf_counter()
    report = IngestReport(dataset=dataset)
    store = None
    ds = None
    try:
        for f in files:
            try:
                episodes, spec, notes, skew, decoded = read(f)
                if ds is None:
                    old = existing_spec(store_path, dataset)
                    if old is not None and (diffs := old.compatible_with(spec)):
                        raise LpsError(f"dataset {dataset!r} exists with other settings: " + "; ".join(diffs))
                    store = Store.open(store_path, mode="a", create=True)
                    ds = store.create_dataset(spec)
                    if on_first is not None:
                        on_first(ds.spec)
                elif diffs := ds.spec.compatible_with(spec):
                    raise LpsError(f"does not match dataset {dataset!r}: " + "; ".join(diffs))
            except LpsError as e:
                msg = str(e)
                report.skipped.append((str(f), msg[len(str(f)) + 2:] if msg.startswith(f"{f}: ") else msg))
                continue
            for ep in episodes:
                if ds.append_episode(ep):
                    report.episodes_added += 1
                    report.frames_added += ep.length
                else:
                    report.episodes_existing += 1
            report.files_ok.append(str(f))
            report.notes += [f"{Path(f).name}: {n}" for n in notes]
            report.worst_skew_s = max(report.worst_skew_s, skew)
            report.decoded += decoded
        if ds is not None and report.episodes_added:
            compute_stats(ds)
    finally:
        if store is not None:
            store.close()
    report.seconds = time.perf_counter() - t0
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
            f"{len(report.skipped)} of {len(files)} {unit}(s) could not be ingested: "
            + "; ".join(f"{f}: {why}" for f, why in report.skipped)
            + f" (the {len(report.files_ok)} other {unit}(s) were ingested, {report.episodes_added} episode(s) added;"
            f" fix or remove the bad {unit}(s) and re-run, or pass --skip-bad to skip them)"
        )
    return report


def ingest_rosbag(
    paths: Sequence[Path],
    store_path: Path,
    dataset: str,
    cfg: RosbagConfig,
    embodiment: str = "unknown",
    task: str = "",
    image_size: tuple[int, int] | None = None,
    progress: bool = False,
    skip_bad: bool = False,
) -> IngestReport:
    """Ingest bags (files, ROS2 bag directories, or directories holding bags) into one dataset.

    ``image_size`` / ``cfg.fps`` default to the existing dataset's when there is one (else 84x84
    and the first bag's image rate); the first bag that reads fixes them for the others.
    A bag that does not read is an error after the others are ingested, unless ``skip_bad``.
    """
    from tqdm import tqdm

    files = [b for p in paths for b in find_bags(Path(p))]
    size_and_rate_defaults(store_path, dataset, image_size, cfg)

    bar = tqdm(files, desc="bags", unit="bag", disable=not progress or len(files) < 2)

    def read(f: Path):
        bar.set_postfix_str(Path(f).name)
        r = read_bag(f, cfg, progress=progress)
        if cfg.fps is None:
            cfg.fps = r.fps  # every later bag is resampled to the first one's rate
        extras = {f"depth_{c}": {"shape": list(cfg.image_size), "dtype": "uint16"} for c in r.depth_cameras}
        spec = DatasetSpec(
            name=dataset, source="rosbag", embodiment=embodiment, task=task, fps=r.fps,
            cameras=r.cameras, image_size=cfg.image_size, action_space=r.action_space, extras=extras,
            provenance={
                "image_topics": dict(zip(cfg.camera_names or [], cfg.image_topics)),
                "action_topic": cfg.action_topic, "action_field": cfg.action_field,
                "episode_split": cfg.episode_split, "clock": cfg.clock, "depth": cfg.depth,
            },
        )
        bar.update(1)
        return r.episodes, spec, r.notes, r.worst_skew_s, r.decoded

    try:
        return ingest_file_episodes(files, Path(store_path), dataset, read, skip_bad=skip_bad)
    finally:
        bar.close()
