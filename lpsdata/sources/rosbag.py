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
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from lpsdata.errors import LpsError
from lpsdata.imaging import imdecode, jpeg_shrink, resize_frames, to_rgb
from lpsdata.schema import (
    ActionSpace,
    DatasetSpec,
    Episode,
    check_name,
)
from lpsdata.sources import path_and_size
from lpsdata.sources.ingest import (
    IngestReport,
    Reading,
    default_workers,
    ingest_files,
    map_ordered,
)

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
def decode_image(
    msg: Any, msgtype: str, where: str, size: tuple[int, int] | None = None, shrink: int = 1
) -> tuple[str, np.ndarray]:
    """``("rgb", (H, W, 3) uint8)`` or ``("depth", (H, W) uint16 millimetres)`` from a
    ``sensor_msgs/Image`` or ``CompressedImage``; resized to ``size = (H, W)`` when given
    (area for colour, nearest for depth: interpolated depth invents surfaces). ``shrink``
    lets JPEG payloads decode at 1/2, 1/4 or 1/8 resolution first (see
    :func:`lpsdata.imaging.jpeg_shrink`). Colour order is converted after resizing: a full-size
    channel flip costs more than the resize. Raises :class:`LpsError` naming ``where`` on an
    unsupported encoding or bad data."""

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
        img = imdecode(buf, shrink)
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




@dataclass
class _Scan:
    """Pass 1 over a bag: every message's time per topic, the kind and JPEG shrink factor of
    each image topic (from its first message), and every action message."""

    stamps: dict[str, list[int]]
    kinds: dict[str, str]
    shrink: dict[str, int]
    actions: list[np.ndarray]
    action_names: list[str] | None


@dataclass
class _Segment:
    """One episode's resampling plan: segment ``index`` spans reference stamps ``a``-``b``; each
    topic contributes message ``picks[topic][k]`` (index in bag order) to tick ``grid[k]``."""

    index: int
    a: int
    b: int
    grid: np.ndarray
    picks: dict[str, np.ndarray]
    skews: dict[str, float]


def read_bag(path: Path, cfg: RosbagConfig, progress: bool = False) -> BagEpisodes:
    """Read one bag into episodes (nothing is written). Raises :class:`LpsError` naming the file
    and the topic on a missing topic, an unsupported type or encoding, or a damaged bag.

    Episode contract: ``images[cam]`` (T, H, W, 3) uint8 RGB at ``cfg.image_size``;
    ``action`` (T, A) float32 when an action topic is given; ``extras["depth_<cam>"]``
    (T, H, W) uint16 with ``depth="store"``; ``info`` = file, segment, start/end (ns and s
    from the bag start), per-topic worst skew (s).
    """
    path = Path(path)
    with BagReader(path) as bag:
        topics = _check_topics(bag, cfg, path)
        scan = _scan(bag, topics, cfg, path, progress)
        notes: list[str] = []
        rgb_topics = [t for t in cfg.image_topics if scan.kinds[t] == "rgb"]
        depth_topics = [t for t in cfg.image_topics if scan.kinds[t] == "depth"]
        if depth_topics and cfg.depth == "ignore":
            notes.append(f"depth topics ignored (use --depth store to keep them): {', '.join(depth_topics)}")
            depth_topics = []
        if not rgb_topics:
            raise LpsError(f"{path}: none of the image topics {cfg.image_topics} holds colour images (only depth)")
        used = rgb_topics + depth_topics + ([cfg.action_topic] if cfg.action_topic else [])
        # sorted times per topic, and the message index (in bag order) of each sorted entry
        order = {t: np.argsort(np.asarray(scan.stamps[t], np.int64), kind="stable") for t in used}
        sorted_t = {t: np.asarray(scan.stamps[t], np.int64)[order[t]] for t in used}
        bag_start = int(min(s[0] for s in sorted_t.values()))
        fps = cfg.fps or estimate_fps(sorted_t[rgb_topics[0]])
        segments, worst = _plan_segments(sorted_t, order, rgb_topics[0], fps, bag_start, cfg, notes)
        if not segments:
            raise LpsError(f"{path}: no episode of at least {cfg.min_frames} frames: " + "; ".join(notes))
        frames, decoded = _decode_picked(bag, scan, segments, rgb_topics + depth_topics, cfg, path, progress)
        action_arr, action_space = _actions(bag, scan, cfg, path)
    cam_of = dict(zip(cfg.image_topics, cfg.camera_names or []))
    episodes = []
    resolved = str(path.resolve())
    identity = path_and_size(path)
    for seg in segments:
        images = {cam_of[t]: np.stack([frames[t][int(i)] for i in seg.picks[t]]) for t in rgb_topics}
        extras = {f"depth_{cam_of[t]}": np.stack([frames[t][int(i)] for i in seg.picks[t]]) for t in depth_topics}
        info = {
            "source": "rosbag",
            "file": resolved,
            "segment": seg.index,
            "start_ns": int(seg.grid[0]),
            "end_ns": int(seg.grid[-1]),
            "start_s": (int(seg.grid[0]) - bag_start) / 1e9,
            "end_s": (int(seg.grid[-1]) - bag_start) / 1e9,
            "fps": fps,
            "clock": cfg.clock,
            "topics": {cam_of[t]: t for t in rgb_topics + depth_topics},
            "action_topic": cfg.action_topic,
            "worst_skew_s": seg.skews,
        }
        episodes.append(Episode(
            # the raw segment bounds do not depend on fps: the same bag gives the same ids;
            # the size tells a bag from another recorded later under the same path
            source_id=f"rosbag:{identity}:{seg.a}-{seg.b}",
            aliases=(f"rosbag:{resolved}:{seg.a}-{seg.b}",),  # the ids of lps before the size was in them
            images=images,
            action=None if action_arr is None else action_arr[seg.picks[cfg.action_topic]],
            extras=extras,
            info=info,
        ))
    return BagEpisodes(
        path=path, episodes=episodes, cameras=[cam_of[t] for t in rgb_topics],
        depth_cameras=[cam_of[t] for t in depth_topics], action_space=action_space, fps=fps,
        notes=notes, worst_skew_s=worst, decoded=decoded,
    )


def _check_topics(bag: BagReader, cfg: RosbagConfig, path: Path) -> list[str]:
    """The topics to read (images, then the action topic), each checked to exist with a type
    this reader understands."""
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
    return topics


def _scan(bag: BagReader, topics: list[str], cfg: RosbagConfig, path: Path, progress: bool) -> _Scan:
    """Pass 1: times of every message, the first image per topic, all actions."""
    scan = _Scan(stamps={t: [] for t in topics}, kinds={}, shrink={}, actions=[], action_names=None)
    total = sum(max(bag.counts.get(t, 0), 0) for t in topics)
    bar = tqdm(total=total, desc=f"scan {path.name}", unit="msg", disable=not progress, leave=False)
    for topic, log_ns, raw in bag.raw(topics):
        bar.update(1)
        scan.stamps[topic].append(log_ns if cfg.clock == "log" else bag.stamp(topic, raw, log_ns))
        if topic == cfg.action_topic:
            scan.actions.append(_action_vector(bag.decode(topic, raw), bag.types[topic], scan, cfg, path))
        elif topic not in scan.kinds:
            scan.kinds[topic], first = decode_image(bag.decode(topic, raw), bag.types[topic], f"{path}: topic {topic!r}")
            scan.shrink[topic] = jpeg_shrink(first.shape, cfg.image_size)
    bar.close()
    for t in topics:
        if not scan.stamps[t]:
            raise LpsError(f"{path}: topic {t!r} has no messages")
    return scan


def _action_vector(msg: Any, msgtype: str, scan: _Scan, cfg: RosbagConfig, path: Path) -> np.ndarray:
    """One action message as a vector in the joint order of the topic's first message."""
    topic = cfg.action_topic
    vec, names = action_of(msg, msgtype, cfg.action_field)
    if scan.action_names is None:
        scan.action_names = names
    elif names != scan.action_names:
        if sorted(names) != sorted(scan.action_names) or len(vec) != len(names):
            raise LpsError(
                f"{path}: action topic {topic!r}: message {len(scan.actions)} has names {names}, "
                f"the first had {scan.action_names}"
            )
        vec = vec[[names.index(n) for n in scan.action_names]]  # same joints, other order
    if len(vec) != len(scan.action_names):
        raise LpsError(
            f"{path}: action topic {topic!r}: message {len(scan.actions)} has {len(vec)} "
            f"{cfg.action_field} values for {len(scan.action_names)} names"
        )
    return vec


def _plan_segments(
    sorted_t: dict[str, np.ndarray], order: dict[str, np.ndarray], reference: str, fps: float, bag_start: int,
    cfg: RosbagConfig, notes: list[str],
) -> tuple[list[_Segment], float]:
    """Episode segments from the reference topic (the whole bag, or cut at gaps), each resampled
    on its own tick grid from the topics' sorted times (``order``: the bag-order index of each
    sorted entry); segments that a topic leaves empty or that are too short are dropped (with a
    note). Returns the segments and the worst skew over all of them."""
    used = list(sorted_t)
    period = 1e9 / fps
    ref = sorted_t[reference]
    if cfg.split_gap is None:
        bounds = [(int(ref[0]), int(ref[-1]))]
    else:
        cuts = np.nonzero(np.diff(ref) > cfg.split_gap * 1e9)[0]
        starts = np.r_[0, cuts + 1]
        ends = np.r_[cuts, len(ref) - 1]
        bounds = [(int(ref[a]), int(ref[b])) for a, b in zip(starts, ends)]

    segments = []
    worst = 0.0
    for k, (a, b) in enumerate(bounds):
        span = f"segment {k} ({(a - bag_start) / 1e9:.2f}-{(b - bag_start) / 1e9:.2f} s)"
        lo, hi = a - period / 2, b + period / 2
        sel = {t: np.nonzero((sorted_t[t] >= lo) & (sorted_t[t] <= hi))[0] for t in used}
        empty = [t for t in used if len(sel[t]) == 0]
        if empty:
            notes.append(f"{span} skipped: no messages on {', '.join(empty)}")
            continue
        start = max(int(sorted_t[t][sel[t][0]]) for t in used)
        end = min(int(sorted_t[t][sel[t][-1]]) for t in used)
        n = int(math.floor((end - start) / period + 1e-6)) + 1 if end >= start else 0
        if n < cfg.min_frames:
            notes.append(f"{span} skipped: {n} frames < {cfg.min_frames}")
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
        segments.append(_Segment(k, a, b, grid, picks, skews))
    return segments, worst


def _decode_picked(
    bag: BagReader, scan: _Scan, segments: list[_Segment], image_topics: list[str], cfg: RosbagConfig,
    path: Path, progress: bool,
) -> tuple[dict[str, dict[int, np.ndarray]], int]:
    """Pass 2: decode (in ``cfg.workers`` threads), convert and resize only the image messages
    the segments picked. Returns ``{topic: {message index: frame}}`` and the messages decoded."""
    needed: dict[str, set[int]] = {t: set() for t in image_topics}
    for seg in segments:
        for t in needed:
            needed[t].update(int(i) for i in seg.picks[t])
    frames: dict[str, dict[int, np.ndarray]] = {t: {} for t in needed}
    seen = dict.fromkeys(needed, -1)
    count = sum(len(v) for v in needed.values())
    remaining = count
    bar = tqdm(total=count, desc=f"decode {path.name}", unit="frame", disable=not progress, leave=False)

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
                                 size=cfg.image_size, shrink=scan.shrink[topic])
        return topic, i, kind, img

    for topic, i, kind, img in map_ordered(decode, picked(), cfg.workers):
        if kind != scan.kinds[topic]:
            raise LpsError(f"{path}: topic {topic!r} message {i} is {kind}, the first message was {scan.kinds[topic]}")
        frames[topic][i] = img
        bar.update(1)
    bar.close()
    missing = [t for t in needed if len(frames[t]) != len(needed[t])]
    if missing:
        raise LpsError(f"{path}: bag ended early on the second read of {', '.join(missing)} (truncated?)")
    return frames, count


def _actions(bag: BagReader, scan: _Scan, cfg: RosbagConfig, path: Path) -> tuple[np.ndarray | None, ActionSpace | None]:
    """Every action message as ``(M, A)`` float32 (in bag order) and the action space; ``(None,
    None)`` without an action topic."""
    if not cfg.action_topic:
        return None, None
    arr = np.stack(scan.actions).astype(np.float32)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise LpsError(f"{path}: action topic {cfg.action_topic!r} message {bad[0]} holds NaN or inf")
    names = list(scan.action_names or [])
    space = ActionSpace(len(names), names, action_kind(bag.types[cfg.action_topic], cfg.action_field))
    if space.dim == 0:
        raise LpsError(f"{path}: action topic {cfg.action_topic!r} has empty {cfg.action_field} vectors")
    return arr, space


# --------------------------------------------------------------------------- bags -> store
def read_rosbag(
    path: Path, cfg: RosbagConfig, dataset: str, embodiment: str = "unknown", task: str = "", progress: bool = False
) -> Reading:
    """The reader of one bag: its episodes (:func:`read_bag`) and the spec of dataset ``dataset``
    they make."""
    r = read_bag(path, cfg, progress=progress)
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
    return Reading(spec, r.episodes, notes=r.notes, worst_skew_s=r.worst_skew_s, decoded=r.decoded)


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

    ``image_size`` / ``cfg.fps`` default to the existing dataset's when there is one (else
    ``cfg.image_size`` and the first bag's image rate); the first bag that reads fixes them for
    the others. A bag that does not read is an error after the others are ingested, unless
    ``skip_bad``. ``cfg`` is not changed.
    """
    files = [b for p in paths for b in find_bags(Path(p))]

    def read(f: Path, bag_cfg: RosbagConfig) -> Reading:
        return read_rosbag(f, bag_cfg, dataset, embodiment, task, progress=progress)

    return ingest_files(files, store_path, dataset, cfg, read, image_size=image_size, skip_bad=skip_bad, progress=progress)
