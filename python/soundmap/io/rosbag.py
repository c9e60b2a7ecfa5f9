"""ROS 1 and ROS 2 bags in and out (issue #17), with the pure-Python ``rosbags`` library (no ROS
install): the audio, the robot's poses and the array's mounting a recorded robot gives.

Reading (``soundmap run --bag``, ``soundmap bag info``):

* **Audio**: ``audio_common_msgs/AudioDataStamped`` (or ``AudioData``) chunks described by a
  (latched) ``audio_common_msgs/AudioInfo`` — ``channels``, ``sample_rate``, ``sample_format``
  S16LE / S32LE / F32LE, ``coding_format`` wave/raw/pcm (MP3 or other coded audio is refused) —
  or ``audio_utils/AudioFrame`` (ODAS's input type: ``format`` signed_16 / signed_32 / float /
  double, ``channel_count``, ``sampling_frequency``, ``frame_sample_count``). Interleaved PCM is
  de-interleaved: channel i is mic i of the array file. A chunk's header stamp is the time of
  its first sample (``audio_stamp="last"``: of its last). Stamps are checked against the sample
  clock: a stamp later than expected by more than half a chunk is a gap (filled with silence and
  reported), a chunk stamped where the previous one already was and holding the same samples
  is a duplicate (dropped and reported); other backwards stamps are an error.
* **Time**: every output time counts in seconds from the first audio sample's header stamp.
  Header stamps are used throughout, never the recorder's arrival times.
* **Poses**: the ``/tf`` chain map -> ... -> base_link (any number of links, dynamic and
  static), or ``nav_msgs/Odometry`` + ``sensor_msgs/LaserScan`` + ``nav_msgs/OccupancyGrid``
  through the MRPT particle filter (the path of ``run --odometry/--scans/--map``).
* **Mounting**: the array file's mic positions are in the audio's ``header.frame_id`` (or
  ``array_frame``); ``/tf_static`` base_link -> that frame places the array on the robot.
  Poses handed to the pipeline are the array frame's planar pose in the map.

Writing (``soundmap sim render --bag``): the same message types, so simulated scenes become
realistic bags (see :func:`write_scene_bag`).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.io.audio import AudioLevels, StreamedAudio

# ---- message types ------------------------------------------------------------------------------

#: Message definitions the ROS stores of rosbags do not ship (registered from their .msg text).
MSG_DEFS: dict[str, str] = {
    "audio_common_msgs/msg/AudioData": "uint8[] data\n",
    "audio_common_msgs/msg/AudioDataStamped":
        "std_msgs/Header header\naudio_common_msgs/AudioData audio\n",
    "audio_common_msgs/msg/AudioInfo":
        "uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\n"
        "string coding_format\n",
    "audio_utils/msg/AudioFrame":
        "std_msgs/Header header\nstring format\nuint32 channel_count\n"
        "uint32 sampling_frequency\nuint32 frame_sample_count\nuint8[] data\n",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}

AUDIO_STAMPED = "audio_common_msgs/msg/AudioDataStamped"
AUDIO_DATA = "audio_common_msgs/msg/AudioData"
AUDIO_INFO = "audio_common_msgs/msg/AudioInfo"
AUDIO_FRAME = "audio_utils/msg/AudioFrame"
ODOMETRY = "nav_msgs/msg/Odometry"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
TF = "tf2_msgs/msg/TFMessage"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"

#: AudioInfo.sample_format -> numpy dtype and the scale to full scale 1.0.
PCM_FORMATS: dict[str, tuple[str, float]] = {
    "S16LE": ("<i2", 1 / 32768.0), "S32LE": ("<i4", 1 / 2147483648.0), "F32LE": ("<f4", 1.0)}
#: AudioFrame.format -> the same.
FRAME_FORMATS: dict[str, tuple[str, float]] = {
    "signed_16": ("<i2", 1 / 32768.0), "signed_32": ("<i4", 1 / 2147483648.0),
    "float": ("<f4", 1.0), "double": ("<f8", 1.0)}
RAW_CODINGS = ("", "wave", "wav", "raw", "pcm")

RECORD_RAW = ("record raw PCM instead: ROS 1 audio_common `roslaunch audio_capture "
              "capture.launch format:=wave sample_format:=S16LE channels:=<mics> "
              "sample_rate:=16000` (or F32LE), or audio_utils' capture_node with format "
              "signed_16 / float, and record that topic")


def typestore(ros: int):
    """The rosbags type store of ROS 1 (Noetic) or ROS 2 (Humble) plus :data:`MSG_DEFS`."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in MSG_DEFS.items():
        if name not in ts.fielddefs:
            types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


# ---- planar and 3-D transforms ------------------------------------------------------------------

@dataclass(frozen=True)
class Transform:
    """A rigid transform parent -> child: translation (m) and unit quaternion (x, y, z, w)."""

    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @classmethod
    def planar(cls, x: float, y: float, yaw: float, z: float = 0.0) -> Transform:
        return cls((float(x), float(y), float(z)),
                   (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))

    @property
    def yaw(self) -> float:
        x, y, z, w = self.rotation
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    @property
    def tilt(self) -> float:
        """Angle (rad) between the child's z axis and the parent's."""
        r = self.matrix()
        return math.acos(max(-1.0, min(1.0, r[2, 2])))

    def matrix(self) -> np.ndarray:
        x, y, z, w = self.rotation
        n = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / n, y / n, z / n, w / n
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    def compose(self, other: Transform) -> Transform:
        """self * other (other expressed in self's child frame)."""
        r = self.matrix()
        t = np.asarray(self.translation) + r @ np.asarray(other.translation)
        x1, y1, z1, w1 = self.rotation
        x2, y2, z2, w2 = other.rotation
        q = (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
             w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)
        return Transform((float(t[0]), float(t[1]), float(t[2])), q)

    def pose2d(self) -> tuple[float, float, float]:
        return (self.translation[0], self.translation[1], self.yaw)


def compose2d(a, b) -> tuple[float, float, float]:
    """Planar a * b for (x, y, theta) triples or (N, 3) arrays."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    out = np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1],
                    a[..., 1] + s * b[..., 0] + c * b[..., 1], a[..., 2] + b[..., 2]], axis=-1)
    return out


def inverse2d(a) -> np.ndarray:
    a = np.asarray(a, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], -a[..., 2]],
                    axis=-1)


def wrap(theta):
    return np.remainder(np.asarray(theta) + np.pi, 2 * np.pi) - np.pi


# ---- writing ------------------------------------------------------------------------------------

def bag_kind(path: Path) -> int:
    """1 for ``*.bag`` (ROS 1), else 2 (a ROS 2 bag folder)."""
    return 1 if Path(path).suffix == ".bag" else 2


class BagWriter:
    """Writes a ROS 1 ``.bag`` or a ROS 2 bag folder (storage ``mcap`` or ``sqlite3``).

    ``add(topic, type, latched)`` once per topic, then ``write(topic, stamp_ns, msg)``; ``msg``
    builds messages by type name with the store's classes (``msg("std_msgs/msg/Header", ...)``).
    """

    def __init__(self, path: str | Path, ros: int | None = None, storage: str = "mcap"):
        self.path = Path(path)
        self.ros = ros or bag_kind(self.path)
        self.ts = typestore(self.ros)
        if self.ros == 1:
            from rosbags.rosbag1 import Writer as W1

            self._w = W1(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as W2

            plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3,
                      "db3": StoragePlugin.SQLITE3}.get(storage)
            if plugin is None:
                raise InputError(f"bag storage {storage!r}: use mcap or sqlite3")
            self._w = W2(self.path, version=9, storage_plugin=plugin)
        self._w.open()
        self._conns: dict[str, object] = {}
        self._seq: dict[str, int] = {}

    def add(self, topic: str, msgtype: str, latched: bool = False) -> None:
        if self.ros == 1:
            self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.ts,
                                                        latching=1 if latched else None)
        else:
            from rosbags.interfaces import (
                Qos,
                QosDurability,
                QosHistory,
                QosLiveliness,
                QosReliability,
                QosTime,
            )

            qos = [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE,
                       QosDurability.TRANSIENT_LOCAL, QosTime(0, 0), QosTime(0, 0),
                       QosLiveliness.AUTOMATIC, QosTime(0, 0), False)] if latched else []
            self._conns[topic] = self._w.add_connection(topic, msgtype, typestore=self.ts,
                                                        offered_qos_profiles=qos)

    def msg(self, typename: str, **fields):
        return self.ts.types[typename](**fields)

    def header(self, stamp_ns: int, frame_id: str, topic: str = ""):
        kw = {}
        if self.ros == 1:
            kw["seq"] = self._seq.get(topic, 0)
            self._seq[topic] = kw["seq"] + 1
        return self.msg("std_msgs/msg/Header", stamp=self.stamp(stamp_ns), frame_id=frame_id,
                        **kw)

    def stamp(self, ns: int):
        return self.msg("builtin_interfaces/msg/Time", sec=int(ns // 1_000_000_000),
                        nanosec=int(ns % 1_000_000_000))

    def transform(self, stamp_ns: int, parent: str, child: str, tr: Transform, topic: str):
        t, q = tr.translation, tr.rotation
        return self.msg(
            "geometry_msgs/msg/TransformStamped", header=self.header(stamp_ns, parent, topic),
            child_frame_id=child,
            transform=self.msg("geometry_msgs/msg/Transform",
                               translation=self.msg("geometry_msgs/msg/Vector3", x=t[0], y=t[1],
                                                    z=t[2]),
                               rotation=self.msg("geometry_msgs/msg/Quaternion", x=q[0], y=q[1],
                                                 z=q[2], w=q[3])))

    def pose(self, tr: Transform):
        t, q = tr.translation, tr.rotation
        return self.msg("geometry_msgs/msg/Pose",
                        position=self.msg("geometry_msgs/msg/Point", x=t[0], y=t[1], z=t[2]),
                        orientation=self.msg("geometry_msgs/msg/Quaternion", x=q[0], y=q[1],
                                             z=q[2], w=q[3]))

    def write(self, topic: str, stamp_ns: int, message) -> None:
        conn = self._conns[topic]
        typ = conn.msgtype  # type: ignore[attr-defined]
        data = (self.ts.serialize_ros1(message, typ) if self.ros == 1
                else self.ts.serialize_cdr(message, typ))
        self._w.write(conn, int(stamp_ns), bytes(data))

    def close(self) -> None:
        self._w.close()


@contextmanager
def staged_bag(out: str | Path) -> Iterator[Path]:
    """A path to write the bag ``out`` to; moved into place only when the block succeeded. An
    existing ``out`` is refused (soundmap never replaces what it may not have written)."""
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise InputError(f"bag {out} exists already: remove it or choose another name "
                         "(soundmap does not replace existing bags)")
    if not out.parent.exists():
        raise InputError(f"bag {out}: folder {out.parent} does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.soundmap-", dir=out.parent))
    try:
        yield tmp / out.name
        os.replace(tmp / out.name, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class SceneBag:
    """What :func:`write_scene_bag` puts in a bag; the frames and rates are the bag's own."""

    mount: Transform  # base_link -> array frame (the laser frame too: see write_scene_bag)
    t0_ns: int = 1_700_000_000 * 1_000_000_000
    audio_format: str = "F32LE"
    audio_type: str = "stamped"  # AudioDataStamped + AudioInfo, or "frame" (AudioFrame)
    chunk: int = 512
    map_frame: str = "map"
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    array_frame: str = "mic_array"
    laser_frame: str = "laser"
    audio_topic: str = "/audio"
    info_topic: str = "/audio_info"


def ns_of(t: np.ndarray | float, t0_ns: int) -> np.ndarray:
    """Stamps (ns) of times t (s) after t0_ns, rounded to the nanosecond."""
    return t0_ns + np.round(np.asarray(t, float) * 1e9).astype(np.int64)


def encode_pcm(samples: np.ndarray, fmt: str) -> bytes:
    """(M, N) float samples -> interleaved little-endian PCM bytes of ``fmt`` (PCM_FORMATS or
    FRAME_FORMATS keys)."""
    dtype, scale = {**PCM_FORMATS, **FRAME_FORMATS}[fmt]
    x = np.asarray(samples).T
    if dtype[1] == "i":
        full = 1.0 / scale
        x = np.clip(np.round(x.astype(np.float64) * full), -full, full - 1)
    return np.ascontiguousarray(x.astype(dtype)).tobytes()


def write_scene_bag(path: str | Path, *, audio: np.ndarray, sample_rate: int, poses,
                    sensors, occupancy, scene: SceneBag, ros: int | None = None,
                    storage: str = "mcap") -> dict[str, int]:
    """A simulated scene as a bag. ``poses`` (soundmap.io.Poses) are the array frame's true
    poses (the simulator's); ``sensors`` (soundmap.robot.SensorData) the array-frame odometry
    increments and scans along them; ``occupancy`` the map. The simulated laser scans from the
    array frame's pose, so the laser frame is mounted where the array is (then ``run --bag``'s
    filter localizes the same frame as ``run --odometry/--scans`` on the simulator's sensor
    log, and both give the same map). Topics: the audio (+ latched
    AudioInfo), /odom (base_link in odom, integrated from the increments, at the sensor rate),
    /scan (in the laser frame), /tf (map -> odom and odom -> base_link at the pose rate: map ->
    odom is the true base_link pose times the odometry's inverse, so the chain gives the true
    pose), /tf_static (base_link -> array and laser frames), /map (latched). Returns the
    message count per topic."""
    s = scene
    w = BagWriter(path, ros, storage)
    counts: dict[str, int] = {}

    def put(topic: str, stamp: int, msg) -> None:
        w.write(topic, stamp, msg)
        counts[topic] = counts.get(topic, 0) + 1

    try:
        mount = np.array(s.mount.pose2d())
        # static transforms first (latched), then the map
        w.add("/tf_static", TF, latched=True)
        put("/tf_static", s.t0_ns, w.msg(TF, transforms=[
            w.transform(s.t0_ns, s.base_frame, s.array_frame, s.mount, "/tf_static"),
            w.transform(s.t0_ns, s.base_frame, s.laser_frame, s.mount, "/tf_static")]))
        w.add("/map", OCCUPANCY_GRID, latched=True)
        put("/map", s.t0_ns, occupancy_grid_msg(w, occupancy, s.t0_ns, s.map_frame))
        # audio
        if s.audio_type == "stamped":
            w.add(s.info_topic, AUDIO_INFO, latched=True)
            put(s.info_topic, s.t0_ns, w.msg(AUDIO_INFO, channels=audio.shape[0],
                                             sample_rate=sample_rate,
                                             sample_format=s.audio_format, bitrate=0,
                                             coding_format="wave"))
            w.add(s.audio_topic, AUDIO_STAMPED)
        else:
            w.add(s.audio_topic, AUDIO_FRAME)
        n = audio.shape[1]
        for a in range(0, n, s.chunk):
            part = audio[:, a:a + s.chunk]
            stamp = s.t0_ns + (a * 1_000_000_000) // sample_rate
            data = np.frombuffer(encode_pcm(part, s.audio_format), np.uint8)
            hdr = w.header(int(stamp), s.array_frame, s.audio_topic)
            if s.audio_type == "stamped":
                msg = w.msg(AUDIO_STAMPED, header=hdr, audio=w.msg(AUDIO_DATA, data=data))
            else:
                msg = w.msg(AUDIO_FRAME, header=hdr, format=s.audio_format,
                            channel_count=audio.shape[0], sampling_frequency=sample_rate,
                            frame_sample_count=part.shape[1], data=data)
            put(s.audio_topic, int(stamp), msg)
        # odometry of base_link: the array-frame increments moved to base_link
        inc_a = np.asarray(sensors.odometry, float).copy()
        inc_a[0] = 0.0
        odo_a = np.zeros((len(inc_a), 3))
        odo_a[0] = mount  # odom frame = base_link's start pose
        for k in range(1, len(inc_a)):
            odo_a[k] = compose2d(odo_a[k - 1], inc_a[k])
        inv_mount = inverse2d(mount)
        odo_b = compose2d(odo_a, inv_mount)
        odo_b[0] = 0.0
        sens_ns = ns_of(sensors.t, s.t0_ns)
        w.add("/odom", ODOMETRY)
        w.add("/scan", LASER_SCAN)
        from soundmap.config import LocalizationConfig

        lcfg = LocalizationConfig()
        fov = math.radians(lcfg.laser_fov_deg)
        cov0 = np.zeros(36)
        for k in range(len(sens_ns)):
            st = int(sens_ns[k])
            tr = Transform.planar(*odo_b[k])
            put("/odom", st, w.msg(
                ODOMETRY, header=w.header(st, s.odom_frame, "/odom"), child_frame_id=s.base_frame,
                pose=w.msg("geometry_msgs/msg/PoseWithCovariance", pose=w.pose(tr),
                           covariance=cov0),
                twist=w.msg("geometry_msgs/msg/TwistWithCovariance",
                            twist=w.msg("geometry_msgs/msg/Twist",
                                        linear=w.msg("geometry_msgs/msg/Vector3", x=0.0, y=0.0,
                                                     z=0.0),
                                        angular=w.msg("geometry_msgs/msg/Vector3", x=0.0,
                                                      y=0.0, z=0.0)),
                            covariance=cov0)))
            r = np.asarray(sensors.scans[k], np.float32)
            r = np.where(np.isfinite(r), r, np.float32(np.inf))
            put("/scan", st, w.msg(
                LASER_SCAN, header=w.header(st, s.laser_frame, "/scan"),
                angle_min=-fov / 2, angle_max=fov / 2,
                angle_increment=fov / (lcfg.laser_rays - 1), time_increment=0.0,
                scan_time=0.0, range_min=0.0, range_max=float(lcfg.laser_max_range),
                ranges=r, intensities=np.zeros(0, np.float32)))
        # /tf at the pose rate: odom -> base_link (odometry interpolated) and map -> odom
        pose_ns = ns_of(poses.t, s.t0_ns)
        truth_a = np.stack([poses.x, poses.y, poses.theta], axis=1)
        truth_b = compose2d(truth_a, inv_mount)
        sens_t = (sens_ns - s.t0_ns) / 1e9
        pt = (pose_ns - s.t0_ns) / 1e9
        odo_unwrapped = odo_b.copy()
        odo_unwrapped[:, 2] = np.unwrap(odo_b[:, 2])
        odo_at = np.stack([np.interp(pt, sens_t, odo_unwrapped[:, i]) for i in range(3)], axis=1)
        map_odom = compose2d(truth_b, inverse2d(odo_at))
        w.add("/tf", TF)
        for k in range(len(pose_ns)):
            st = int(pose_ns[k])
            put("/tf", st, w.msg(TF, transforms=[
                w.transform(st, s.map_frame, s.odom_frame, Transform.planar(*map_odom[k]), "/tf"),
                w.transform(st, s.odom_frame, s.base_frame, Transform.planar(*odo_at[k]),
                            "/tf")]))
    except BaseException:
        w.close()
        raise
    w.close()
    return counts


def occupancy_grid_msg(w: BagWriter, occ, stamp_ns: int, frame: str):
    """nav_msgs/OccupancyGrid of a soundmap.robot.OccupancyMap (row 0 = lowest y, as ROS)."""
    info = w.msg("nav_msgs/msg/MapMetaData", map_load_time=w.stamp(stamp_ns),
                 resolution=float(occ.resolution), width=occ.width, height=occ.height,
                 origin=w.pose(Transform.planar(occ.origin[0], occ.origin[1], 0.0)))
    return w.msg(OCCUPANCY_GRID, header=w.header(stamp_ns, frame, "/map"), info=info,
                 data=np.ascontiguousarray(occ.cells, np.int8).reshape(-1))


# ---- reading ------------------------------------------------------------------------------------

AUDIO_TYPES = (AUDIO_STAMPED, AUDIO_FRAME, AUDIO_DATA)


@dataclass
class Topic:
    name: str
    msgtype: str
    count: int
    first_ns: int | None = None
    last_ns: int | None = None
    latched: bool = False

    @property
    def duration(self) -> float:
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9

    @property
    def rate_hz(self) -> float | None:
        d = self.duration
        return (self.count - 1) / d if self.count > 1 and d > 0 else None


@dataclass
class AudioFormat:
    """What the audio topic says about its samples."""

    topic: str
    msgtype: str
    channels: int
    sample_rate: int
    sample_format: str
    dtype: str
    scale: float
    coding: str = ""
    info_topic: str | None = None
    frame_id: str = ""

    def text(self) -> str:
        src = f"{self.info_topic} (AudioInfo)" if self.info_topic else "the messages"
        return (f"{self.channels} ch, {self.sample_rate} Hz, {self.sample_format}"
                f"{', ' + self.coding if self.coding else ''} (from {src}), "
                f"frame {self.frame_id or '(none)'}")


@dataclass
class AudioReport:
    """The audio's stamps checked against its sample clock (seconds from the first sample)."""

    chunks: int = 0
    chunk_samples: int = 0
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (t, seconds of silence)
    duplicates: list[float] = field(default_factory=list)  # t of each dropped chunk
    max_jitter_s: float = 0.0
    drift_s: float = 0.0  # last stamp minus its sample-clock time
    stamped: bool = True

    def lines(self) -> list[str]:
        out = [f"{self.chunks} chunks of {self.chunk_samples} samples; stamps within "
               f"{self.max_jitter_s * 1000:.2f} ms of the sample clock, drift "
               f"{self.drift_s * 1000:.2f} ms at the end"]
        if not self.stamped:
            out.append("AudioData has no header: times come from the bag's record times of "
                       "the first chunk (they lag the capture)")
        for t, d in self.gaps:
            out.append(f"gap: {d:.3f} s missing at t = {t:.3f} s (filled with silence)")
        for t in self.duplicates:
            out.append(f"duplicate chunk at t = {t:.3f} s (dropped)")
        return out

    def json(self) -> dict:
        return {"chunks": self.chunks, "chunk_samples": self.chunk_samples,
                "gaps": [{"t": t, "seconds": d} for t, d in self.gaps],
                "duplicates": [{"t": t} for t in self.duplicates],
                "max_jitter_s": self.max_jitter_s, "drift_s": self.drift_s,
                "stamped": self.stamped}


class BagAudioStream(StreamedAudio):
    """A bag's audio topic as a StreamedAudio: its length and stamp report come from a scan
    that decodes nothing; blocks() decodes chunk by chunk (gaps as silence, duplicates dropped),
    so a bag of any length is run in bounded memory. The bag must stay open while reading."""

    def __init__(self, bag: Bag, fmt: AudioFormat, audio_stamp: str = "first"):
        self.bag, self.fmt, self.audio_stamp = bag, fmt, audio_stamp
        self.t0_ns, self.frames, self.report = bag.scan_audio(fmt, audio_stamp)
        self.sample_rate = fmt.sample_rate
        self.channels = fmt.channels
        self.levels = AudioLevels()

    def blocks(self, size: int = 16384) -> Iterator[np.ndarray]:
        for block in self.bag.audio_blocks(self.fmt, self.audio_stamp, max_block=size):
            self.levels.add(block)
            yield block


@dataclass
class LinkSeries:
    """One /tf link over time: planar poses of child in parent at stamps (ns)."""

    parent: str
    child: str
    stamps: np.ndarray
    poses: np.ndarray  # (N, 3) x, y, yaw (unwrapped)

    def at(self, ns: np.ndarray) -> np.ndarray:
        t = (np.asarray(ns) - self.stamps[0]) / 1e9
        ts = (self.stamps - self.stamps[0]) / 1e9
        return np.stack([np.interp(t, ts, self.poses[:, i]) for i in range(3)], axis=1)


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _tr(msg) -> Transform:
    t, q = msg.translation, msg.rotation
    return Transform((float(t.x), float(t.y), float(t.z)),
                     (float(q.x), float(q.y), float(q.z), float(q.w)))


def _pose_tr(p) -> Transform:
    return Transform((float(p.position.x), float(p.position.y), float(p.position.z)),
                     (float(p.orientation.x), float(p.orientation.y), float(p.orientation.z),
                      float(p.orientation.w)))


class Bag:
    """An open bag (ROS 1 ``.bag`` or ROS 2 folder) and what soundmap can use of it."""

    def __init__(self, path: str | Path):
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"bag {self.path} does not exist")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise InputError(f"bag {self.path}: a ROS 2 bag folder needs its metadata.yaml "
                             "(give the folder `ros2 bag record` wrote), or give a ROS 1 .bag "
                             "or a single .mcap / .db3 file")
        if self.path.is_file() and self.path.suffix not in (".bag", ".mcap", ".db3"):
            raise InputError(f"bag {self.path}: expected a ROS 1 .bag, a ROS 2 bag folder or a "
                             "ROS 2 .mcap / .db3 file")
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore(2))
            self._reader.open()
        except Exception as e:  # noqa: BLE001 - rosbags' parsers raise what a damaged file
            # makes them hit (AnyReaderError, struct.error, IndexError, MemoryError when a
            # length field claims more than the machine has, ...): one message for all
            raise InputError(f"bag {self.path} cannot be read ({type(e).__name__}: "
                             f"{str(e)[:200]}): give a ROS 1 .bag file or a ROS 2 bag folder "
                             "(.db3 or .mcap storage)") from e
        r = self._reader
        self.ros = 2 if r.is2 else 1
        self.topics: dict[str, Topic] = {}
        for conn in r.connections:
            latched = False
            ext = conn.ext
            if getattr(ext, "latching", None):
                latched = True
            for q in getattr(ext, "offered_qos_profiles", []) or []:
                if getattr(getattr(q, "durability", None), "name", "") == "TRANSIENT_LOCAL":
                    latched = True
            top = self.topics.setdefault(conn.topic, Topic(conn.topic, conn.msgtype, 0))
            top.count += conn.msgcount
            top.latched = top.latched or latched
        self._cache: dict[str, list[tuple[int, object]]] = {}
        self._tree: TfTree | None = None

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def messages(self, topic: str) -> list[tuple[int, object]]:
        """(record time ns, message) of a topic, in record order (cached: for the small topics;
        the audio goes through iter_messages)."""
        if topic not in self._cache:
            out = list(self.iter_messages(topic))
            self._cache[topic] = out
            top = self.topics[topic]
            if out:
                top.first_ns, top.last_ns = out[0][0], out[-1][0]
        return self._cache[topic]

    def first_message(self, topic: str) -> tuple[int, object] | None:
        """The first (record time ns, message) of a topic, or None; decodes only that one (a
        long recording's /scan or /odom is not cached whole to look at its first message)."""
        return next(iter(self.iter_messages(topic)), None)

    def iter_messages(self, topic: str) -> Iterator[tuple[int, object]]:
        """(record time ns, message) of a topic, in record order, one at a time (nothing kept:
        a long recording's audio is never held whole)."""
        if topic in self._cache:
            yield from self._cache[topic]
            return
        conns = [c for c in self._reader.connections if c.topic == topic]
        try:
            for conn, t, raw in self._reader.messages(connections=conns):
                yield t, self._reader.deserialize(raw, conn.msgtype)
        except Exception as e:  # noqa: BLE001 - rosbags' decoders on damaged data
            raise InputError(f"bag {self.path}, topic {topic}: cannot decode a message "
                             f"({type(e).__name__}: {str(e)[:200]})") from e

    def record_span(self, topic: str) -> None:
        """Fill a topic's first/last record times without keeping its messages."""
        top = self.topics[topic]
        if top.first_ns is not None or topic in self._cache:
            return
        conns = [c for c in self._reader.connections if c.topic == topic]
        first = last = None
        try:
            for _conn, t, _raw in self._reader.messages(connections=conns):
                first = t if first is None else first
                last = t
        except Exception as e:  # noqa: BLE001 - rosbags' readers on damaged data
            raise InputError(f"bag {self.path}, topic {topic}: cannot read its messages "
                             f"({type(e).__name__}: {str(e)[:200]})") from e
        top.first_ns, top.last_ns = first, last

    def of_type(self, *types: str) -> list[str]:
        return [n for n, t in sorted(self.topics.items()) if t.msgtype in types]

    def pick(self, what: str, types: tuple[str, ...], given: str | None, flag: str,
             required: bool = True) -> str | None:
        """The topic of one of ``types``: ``given`` (checked), else the only one in the bag."""
        names = ", ".join(types)
        if given:
            if given not in self.topics:
                raise InputError(f"bag {self.path} has no topic {given} ({flag}); its topics: "
                                 f"{', '.join(sorted(self.topics)) or '(none)'}")
            if self.topics[given].msgtype not in types:
                raise InputError(f"bag {self.path}: {given} ({flag}) is "
                                 f"{self.topics[given].msgtype}, expected {names}")
            return given
        found = self.of_type(*types)
        if not found:
            if required:
                raise InputError(f"bag {self.path} has no {what} topic (type {names}); its "
                                 f"topics: {self._listing()}")
            return None
        if len(found) > 1:
            # a conventional name wins, else ask
            for conv in ("/audio", "/odom", "/scan", "/map"):
                if conv in found:
                    return conv
            raise InputError(f"bag {self.path} has several {what} topics ({', '.join(found)}): "
                             f"choose one with {flag}")
        return found[0]

    def _listing(self) -> str:
        return ", ".join(f"{n} [{t.msgtype}]" for n, t in sorted(self.topics.items())) or \
            "(none)"

    # ---- audio ---------------------------------------------------------------------------
    def audio_format(self, topic: str) -> AudioFormat:
        top = self.topics[topic]
        first = next((m for _t, m in self.iter_messages(topic)), None)
        if first is None:
            raise InputError(f"bag {self.path}: audio topic {topic} has no messages")
        if top.msgtype == AUDIO_FRAME:
            fmt = str(first.format)
            if fmt not in FRAME_FORMATS:
                raise InputError(
                    f"bag {self.path}, {topic}: AudioFrame format {fmt!r} is not supported "
                    f"(field format: use {', '.join(FRAME_FORMATS)}); {RECORD_RAW}")
            dtype, scale = FRAME_FORMATS[fmt]
            return AudioFormat(topic, top.msgtype, int(first.channel_count),
                               int(first.sampling_frequency), fmt, dtype, scale,
                               frame_id=str(first.header.frame_id))
        infos = self.of_type(AUDIO_INFO)
        if not infos:
            raise InputError(f"bag {self.path}: {topic} ({top.msgtype.split('/')[-1]}) needs an "
                             "audio_common_msgs/AudioInfo topic (channels, sample_rate, "
                             "sample_format); record the capture node's audio_info topic too")
        if len(infos) > 1:
            base = topic.rsplit("/", 1)[0]
            near = [i for i in infos if i.rsplit("/", 1)[0] == base]
            infos = near[:1] or infos[:1]
        info_topic = infos[0]
        im = self.messages(info_topic)
        if not im:
            raise InputError(f"bag {self.path}: {info_topic} (AudioInfo) has no messages")
        info = im[0][1]
        coding = str(info.coding_format).strip().lower()
        if coding not in RAW_CODINGS:
            raise InputError(
                f"bag {self.path}: {topic} holds {coding!r}-coded audio ({info_topic} "
                f"coding_format = {info.coding_format!r}); soundmap needs the raw samples "
                f"(coded audio loses the inter-channel timing the array needs): {RECORD_RAW}")
        sf = str(info.sample_format).strip().upper()
        if sf not in PCM_FORMATS:
            raise InputError(
                f"bag {self.path}: {info_topic} sample_format {info.sample_format!r} is not "
                f"supported (use {', '.join(PCM_FORMATS)}); {RECORD_RAW}")
        dtype, scale = PCM_FORMATS[sf]
        frame_id = str(first.header.frame_id) if top.msgtype == AUDIO_STAMPED else ""
        return AudioFormat(topic, top.msgtype, int(info.channels), int(info.sample_rate), sf,
                           dtype, scale, coding, info_topic, frame_id)

    def _walk_audio(self, fmt: AudioFormat, audio_stamp: str, rep: AudioReport,
                    decode: bool) -> Iterator[tuple[int, int, np.ndarray | None]]:
        """The audio topic laid on its sample clock, one chunk at a time: (first stamp ns,
        samples, (M, n) float32 chunk, or None for n samples of silence filling a gap, or for
        any chunk when not decoding). Gaps, dropped duplicates and jitter go into rep; every
        refusal is raised here, so a scan (decode=False) refuses what a run would."""
        c = fmt.channels
        if c < 1:
            raise InputError(f"bag {self.path}: {fmt.info_topic or fmt.topic} says "
                             f"{c} channels (field channels / channel_count)")
        from soundmap.limits import MAX_BAG_GAP_S, check_audio_header

        check_audio_header(f"bag {self.path}, {fmt.info_topic or fmt.topic}", fmt.sample_rate, c)
        width = np.dtype(fmt.dtype).itemsize
        pos = 0  # samples so far (incl. silence)
        t0: int | None = None
        prev_stamp: int | None = None
        prev_raw: bytes | None = None
        tol_ns: float | None = None
        for k, (rec_ns, m) in enumerate(self.iter_messages(fmt.topic)):
            if fmt.msgtype == AUDIO_FRAME:
                raw = bytes(m.data)
                if int(m.channel_count) != c or int(m.sampling_frequency) != fmt.sample_rate \
                        or str(m.format) != fmt.sample_format:
                    raise InputError(f"bag {self.path}, {fmt.topic} message {k}: format changes "
                                     "mid-recording (channel_count / sampling_frequency / "
                                     "format); record one stream")
                if len(raw) != int(m.frame_sample_count) * c * width:
                    raise InputError(
                        f"bag {self.path}, {fmt.topic} message {k}: {len(raw)} bytes but "
                        f"frame_sample_count {m.frame_sample_count} x channel_count {c} x "
                        f"{width} bytes = {int(m.frame_sample_count) * c * width}")
            else:
                raw = bytes(m.audio.data if fmt.msgtype == AUDIO_STAMPED else m.data)
            if len(raw) % (c * width):
                raise InputError(
                    f"bag {self.path}, {fmt.topic} message {k}: {len(raw)} bytes is not a whole "
                    f"number of {c}-channel {fmt.sample_format} samples ({c * width} bytes "
                    f"each): does AudioInfo channels = {c} match the recording?")
            n = len(raw) // (c * width)
            if n == 0:
                continue
            stamp = _ns(m.header.stamp) if rep.stamped else None
            if stamp is None:
                stamp = rec_ns if t0 is None else int(t0 + pos * 1e9 / fmt.sample_rate)
            if audio_stamp == "last":
                stamp -= int(round((n - 1) * 1e9 / fmt.sample_rate))
            if t0 is None:
                t0 = stamp
                tol_ns = 0.5 * n * 1e9 / fmt.sample_rate
                rep.chunk_samples = n
            else:
                assert tol_ns is not None
                expected = t0 + pos * 1e9 / fmt.sample_rate
                delta = stamp - expected
                if delta > tol_ns:
                    gap = int(round(delta * fmt.sample_rate / 1e9))
                    if gap > MAX_BAG_GAP_S * fmt.sample_rate:
                        raise InputError(
                            f"bag {self.path}, {fmt.topic} message {k}: its stamp is "
                            f"{delta / 1e9:.6g} s after the audio so far, more than the "
                            f"{MAX_BAG_GAP_S:g} s of silence a gap may be filled with (a wrong "
                            "stamp? --audio-stamp says which sample a stamp is of)")
                    rep.gaps.append((pos / fmt.sample_rate, gap / fmt.sample_rate))
                    yield t0, gap, None
                    pos += gap
                elif delta < -tol_ns:
                    if stamp == prev_stamp or raw == prev_raw:
                        rep.duplicates.append((stamp - t0) / 1e9)
                        continue
                    raise InputError(
                        f"bag {self.path}, {fmt.topic} message {k}: header stamp "
                        f"{(stamp - t0) / 1e9:.4f} s is {-delta / 1e6:.1f} ms before the end of "
                        f"the audio so far ({pos / fmt.sample_rate:.4f} s) and the samples "
                        "differ: chunks overlap or come out of order (check the capture "
                        "node's stamps)")
                else:
                    rep.max_jitter_s = max(rep.max_jitter_s, abs(delta) / 1e9)
                rep.drift_s = delta / 1e9 if abs(delta) <= tol_ns else rep.drift_s
            x = None
            if decode:
                x = np.frombuffer(raw, fmt.dtype).reshape(n, c).T.astype(np.float32)
                if fmt.scale != 1.0:
                    x *= np.float32(fmt.scale)
                bad = ~np.isfinite(x)
                if bad.any():
                    ch, fr = np.argwhere(bad)[0]
                    raise InputError(f"bag {self.path}, {fmt.topic}: NaN or Inf sample (channel "
                                     f"{ch}, t = {(pos + fr) / fmt.sample_rate:.3f} s)")
            yield t0, n, x
            pos += n
            rep.chunks += 1
            prev_stamp, prev_raw = stamp, raw
        if t0 is None:
            raise InputError(f"bag {self.path}: audio topic {fmt.topic} holds no samples")

    def scan_audio(self, fmt: AudioFormat, audio_stamp: str = "first"
                   ) -> tuple[int, int, AudioReport]:
        """(first sample's stamp ns, samples per channel incl. filled gaps, stamp report) of the
        audio topic, without decoding or keeping its samples (NaN/Inf are found when read)."""
        rep = AudioReport(stamped=fmt.msgtype != AUDIO_DATA)
        t0, total = 0, 0
        for first, n, _x in self._walk_audio(fmt, audio_stamp, rep, decode=False):
            t0 = first
            total += n
        return t0, total, rep

    def audio_blocks(self, fmt: AudioFormat, audio_stamp: str = "first",
                     max_block: int = 16384) -> Iterator[np.ndarray]:
        """The audio as consecutive (M, n) float32 blocks (gaps as silence, at most max_block
        samples each; duplicates dropped): the samples read_audio returns, in bounded memory."""
        rep = AudioReport(stamped=fmt.msgtype != AUDIO_DATA)
        for _t0, n, x in self._walk_audio(fmt, audio_stamp, rep, decode=True):
            if x is not None:
                yield x
                continue
            for a in range(0, n, max_block):
                yield np.zeros((fmt.channels, min(max_block, n - a)), np.float32)

    def read_audio(self, fmt: AudioFormat, audio_stamp: str = "first"
                   ) -> tuple[np.ndarray, int, AudioReport]:
        """(M, N) float32 samples, the first sample's stamp (ns) and the stamp report: the
        audio read whole (``run --bag --resample``), within MAX_READ_SAMPLES."""
        from soundmap.limits import MAX_READ_SAMPLES

        t0, total, rep = self.scan_audio(fmt, audio_stamp)
        if total * fmt.channels > MAX_READ_SAMPLES:
            raise InputError(f"bag {self.path}, {fmt.topic}: {total} samples x {fmt.channels} "
                             f"channels is more than {MAX_READ_SAMPLES} samples, the limit of a "
                             "bag's audio read whole (--resample reads it whole: resample the "
                             "recording beforehand, or record at the array's rate)")
        parts = list(self.audio_blocks(fmt, audio_stamp))
        return np.ascontiguousarray(np.concatenate(parts, axis=1), np.float32), t0, rep

    # ---- tf ------------------------------------------------------------------------------------
    def tf_tree(self) -> TfTree:
        if self._tree is not None:
            return self._tree
        tree = TfTree()
        for name in self.of_type(TF):
            static = name.endswith("tf_static") or self.topics[name].latched
            # One message at a time: /tf at 10-100 Hz is as long as the recording, and its
            # decoded messages (~10 kB each) are not kept, only the planar poses.
            for _t, m in self.iter_messages(name):
                for ts in m.transforms:
                    tree.add(str(ts.header.frame_id).lstrip("/"),
                             str(ts.child_frame_id).lstrip("/"), _ns(ts.header.stamp),
                             _tr(ts.transform), static, name)
        tree.finish()
        self._tree = tree
        return tree


class TfTree:
    """Static and dynamic /tf links; lookups walk from the child up to the parent frame."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, Transform]] = {}
        self._dyn: dict[str, tuple[str, list[int], list[tuple[float, float, float]]]] = {}
        self.dynamic: dict[str, LinkSeries] = {}
        self.sources: dict[str, str] = {}

    def add(self, parent: str, child: str, stamp: int, tr: Transform, static: bool,
            topic: str) -> None:
        self.sources.setdefault(child, topic)
        if static:
            self.static[child] = (parent, tr)
        else:
            p, st, ps = self._dyn.setdefault(child, (parent, [], []))
            if p != parent:
                raise InputError(f"/tf: frame {child} has two parents ({p} and {parent})")
            st.append(stamp)
            ps.append(tr.pose2d())

    def finish(self) -> None:
        for child, (parent, st, ps) in self._dyn.items():
            order = np.argsort(np.asarray(st, np.int64), kind="stable")
            stamps = np.asarray(st, np.int64)[order]
            poses = np.asarray(ps, float)[order]
            keep = np.concatenate([[True], np.diff(stamps) > 0])
            poses = poses[keep]
            poses[:, 2] = np.unwrap(poses[:, 2])
            self.dynamic[child] = LinkSeries(parent, child, stamps[keep], poses)
        self._dyn.clear()  # the lists are in the arrays now

    def frames(self) -> list[str]:
        out = set(self.static) | set(self.dynamic)
        out |= {p for p, _ in self.static.values()} | {d.parent for d in self.dynamic.values()}
        return sorted(out)

    def parent(self, frame: str) -> str | None:
        if frame in self.dynamic:
            return self.dynamic[frame].parent
        if frame in self.static:
            return self.static[frame][0]
        return None

    def path(self, parent: str, child: str) -> list[str] | None:
        """Frames from child up to parent ([child, ..., parent]), or None."""
        chain = [child]
        while chain[-1] != parent:
            p = self.parent(chain[-1])
            if p is None or p in chain:
                return None
            chain.append(p)
        return chain

    def explain_missing(self, parent: str, child: str, hint: str) -> str:
        chain = [child]
        while True:
            p = self.parent(chain[-1])
            if p is None or p in chain:
                break
            chain.append(p)
        have = " <- ".join(reversed(chain)) if len(chain) > 1 else "no link at all"
        known = ", ".join(self.frames()) or "(no /tf or /tf_static messages)"
        return (f"no /tf link from {parent} to {child}: the bag has {have} (frames: {known}); "
                f"{hint}")

    def static_lookup(self, parent: str, child: str) -> Transform | None:
        """parent -> child through static links only (None if there is no such chain)."""
        chain = self.path(parent, child)
        if chain is None or any(f in self.dynamic for f in chain[:-1]):
            return None
        tr = Transform((0.0, 0.0, 0.0))
        for f in reversed(chain[:-1]):
            tr = tr.compose(self.static[f][1])
        return tr

    def is_static_chain(self, parent: str, child: str) -> bool:
        return self.static_lookup(parent, child) is not None

    def planar_series(self, parent: str, child: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(stamps ns, (N, 3) planar poses) of child in parent at the union of the dynamic
        links' stamps where all of them are defined; None if there is no chain."""
        chain = self.path(parent, child)
        if chain is None:
            return None
        links = chain[:-1]  # each frame with its parent link
        dyn = [self.dynamic[f] for f in links if f in self.dynamic]
        if not dyn:
            return None
        lo = max(int(d.stamps[0]) for d in dyn)
        hi = min(int(d.stamps[-1]) for d in dyn)
        stamps = np.unique(np.concatenate([d.stamps for d in dyn]))
        stamps = stamps[(stamps >= lo) & (stamps <= hi)]
        pose: np.ndarray | None = None
        for f in reversed(links):  # from the parent end down to the child
            if f in self.dynamic:
                link = self.dynamic[f].at(stamps)
            else:
                link = np.broadcast_to(np.array(self.static[f][1].pose2d()), (len(stamps), 3))
            pose = np.array(link) if pose is None else compose2d(pose, link)
        assert pose is not None
        return stamps, pose


# ---- the run's inputs from a bag ----------------------------------------------------------------

@dataclass
class BagOptions:
    audio_topic: str | None = None
    odom_topic: str | None = None
    scan_topic: str | None = None
    map_topic: str | None = None
    array_frame: str | None = None
    base_frame: str = "base_link"
    map_frame: str = "map"
    poses_from: str | None = None  # "tf" | "filter" | None (tf when the chain exists)
    audio_stamp: str = "first"
    strict: bool = False


@dataclass
class BagPlan:
    """What ``run --bag`` uses of a bag (``bag info`` prints it; ``run`` checks it first)."""

    bag: Path
    ros: int
    audio: AudioFormat
    array_frame: str
    mount: Transform | None  # base_link -> array frame (None: the array file is in base_link)
    poses_from: str
    tf_chain: list[str] | None
    odom_topic: str | None = None
    scan_topic: str | None = None
    map_topic: str | None = None
    laser_frame: str | None = None
    laser_mount: Transform | None = None
    notes: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"audio: {self.audio.topic} [{self.audio.msgtype}] {self.audio.text()}"]
        if self.mount is None:
            out.append(f"array: its file's mic positions are in {self.array_frame} (robot frame)")
        else:
            x, y, z = self.mount.translation
            out.append(f"array mounting: /tf_static base_link -> {self.array_frame}: "
                       f"({x:.3f}, {y:.3f}, {z:.3f}) m, yaw {math.degrees(self.mount.yaw):.2f} "
                       f"deg, tilt {math.degrees(self.mount.tilt):.2f} deg")
        if self.poses_from == "file":
            out.append("poses: the --poses file")
        elif self.poses_from == "tf":
            out.append(f"poses: /tf {' -> '.join(reversed(self.tf_chain or []))}")
        else:
            out.append(f"poses: particle filter on {self.odom_topic} + {self.scan_topic} "
                       f"(laser frame {self.laser_frame}) + {self.map_topic}")
        out += [f"note: {n}" for n in self.notes]
        return out


def plan_bag(bag: Bag, opts: BagOptions, *, channels: int | None = None,
             sample_rate: int | None = None, resample: bool = False) -> BagPlan:
    """Check everything a run needs before any processing; errors name the topic/frame/field."""
    audio_topic = bag.pick("audio", AUDIO_TYPES, opts.audio_topic, "--audio-topic")
    assert audio_topic is not None
    fmt = bag.audio_format(audio_topic)
    src = f"{fmt.info_topic} channels" if fmt.info_topic else f"{fmt.topic} channel_count"
    if channels is not None and fmt.channels != channels:
        raise InputError(f"bag {bag.path}: {src} = {fmt.channels} but the array has {channels} "
                         "mics; channel i must be mic i of the array file (give the array "
                         "file of this recording)")
    if sample_rate is not None and fmt.sample_rate != sample_rate and not resample:
        raise InputError(f"bag {bag.path}: the audio is at {fmt.sample_rate} Hz "
                         f"({fmt.info_topic or fmt.topic} sample_rate); soundmap runs at "
                         f"{sample_rate} Hz: pass --resample")
    tree = bag.tf_tree()
    notes: list[str] = []
    base = opts.base_frame
    array_frame = (opts.array_frame or fmt.frame_id).lstrip("/")
    if not array_frame:
        raise InputError(f"bag {bag.path}: {fmt.topic} has an empty header.frame_id; name the "
                         "array's frame with --array-frame FRAME (or --array-frame base_link if "
                         "the array file is in the robot frame)")
    mount: Transform | None = None
    if array_frame != base:
        mount = tree.static_lookup(base, array_frame)
        if mount is None:
            if tree.path(base, array_frame) is not None:
                raise InputError(f"bag {bag.path}: {base} -> {array_frame} moves (it is on /tf, "
                                 "not /tf_static); soundmap needs a fixed array mounting")
            raise InputError(tree.explain_missing(
                base, array_frame,
                f"publish the array's mounting on /tf_static ({base} -> {array_frame}), or "
                f"pass --array-frame {base} if the array file's mic positions are already in "
                "the robot frame"))
    chain = tree.path(opts.map_frame, base)
    has_tf = chain is not None and tree.planar_series(opts.map_frame, base) is not None
    poses_from = opts.poses_from or ("tf" if has_tf else "filter")
    plan = BagPlan(bag.path, bag.ros, fmt, array_frame, mount, poses_from,
                   chain if has_tf else None, notes=notes)
    if poses_from == "tf":
        if not has_tf:
            raise InputError(tree.explain_missing(
                opts.map_frame, base,
                f"record /tf with {opts.map_frame} -> odom (a localization node) and odom -> "
                f"{base}, or use --poses-from filter with /odom, /scan and /map"))
    else:
        plan.odom_topic = bag.pick("odometry", (ODOMETRY,), opts.odom_topic, "--odom-topic")
        plan.scan_topic = bag.pick("laser scan", (LASER_SCAN,), opts.scan_topic, "--scan-topic")
        plan.map_topic = bag.pick("map", (OCCUPANCY_GRID,), opts.map_topic, "--map-topic")
        scan0 = bag.first_message(plan.scan_topic)  # type: ignore[arg-type]
        if scan0 is None:
            raise InputError(f"bag {bag.path}: {plan.scan_topic} has no messages")
        laser = str(scan0[1].header.frame_id).lstrip("/") or base
        plan.laser_frame = laser
        odom0 = bag.first_message(plan.odom_topic)  # type: ignore[arg-type]
        if odom0 is None:
            raise InputError(f"bag {bag.path}: {plan.odom_topic} has no messages")
        child = str(odom0[1].child_frame_id).lstrip("/") or base
        if child != base:
            raise InputError(f"bag {bag.path}: {plan.odom_topic} child_frame_id is {child}, "
                             f"not {base}; pass --base-frame {child}")
        if laser != base:
            plan.laser_mount = tree.static_lookup(base, laser)
            if plan.laser_mount is None:
                raise InputError(tree.explain_missing(
                    base, laser, f"publish the laser's mounting on /tf_static ({base} -> "
                    f"{laser}; the frame_id of {plan.scan_topic})"))
    return plan


@dataclass
class BagInput:
    """A bag's audio, times and pose source, ready for the pipeline: the audio as a stream
    (read as the chain goes), or as samples read whole (``samples``, for --resample)."""

    plan: BagPlan
    samples: np.ndarray | None
    sample_rate: int
    t0_ns: int
    report: AudioReport
    poses: object | None = None  # soundmap.io.Poses (tf)
    steps: list | None = None  # (t, (dx, dy, dtheta) laser frame, ranges) (filter)
    occupancy: object | None = None
    start: tuple[float, float, float] | None = None  # filter start, laser frame
    laser_to_array: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stream: BagAudioStream | None = None

    @property
    def frames(self) -> int:
        """Samples per channel (filled gaps included)."""
        return self.stream.frames if self.stream is not None else int(self.samples.shape[1])

    def json(self) -> dict:
        p = self.plan
        d: dict = {"bag": str(p.bag), "ros": p.ros, "audio_topic": p.audio.topic,
                   "audio_type": p.audio.msgtype, "channels": p.audio.channels,
                   "sample_rate": p.audio.sample_rate, "sample_format": p.audio.sample_format,
                   "first_sample_stamp_ns": self.t0_ns, "array_frame": p.array_frame,
                   "poses_from": p.poses_from, "audio": self.report.json()}
        if self.start is not None:
            d["filter_start"] = [float(v) for v in self.start]
        if p.mount is not None:
            d["mount"] = {"translation": list(p.mount.translation),
                          "rotation": list(p.mount.rotation)}
        if p.poses_from == "tf":
            d["tf_chain"] = list(reversed(p.tf_chain or []))
        else:
            d.update(odom_topic=p.odom_topic, scan_topic=p.scan_topic, map_topic=p.map_topic,
                     laser_frame=p.laser_frame)
        return d


def array_geometry(geo, plan: BagPlan):
    """The array file's mics in the planar frame the poses describe: the array frame itself
    when it is level (the file's numbers unchanged), else levelled (tilt applied)."""
    from soundmap.io.arrays import ArrayGeometry

    if plan.mount is None or plan.mount.tilt < 1e-9:
        return geo
    m = plan.mount
    r_level = Transform.planar(0.0, 0.0, m.yaw).matrix()
    mics = (r_level.T @ m.matrix() @ geo.mics.T).T  # about the array frame's origin, levelled
    return ArrayGeometry(geo.name, mics)


def audio_input(bag: Bag, plan: BagPlan, opts: BagOptions, *, whole: bool = False) -> BagInput:
    """The bag's audio alone: streamed (the default) or read whole; --strict refuses gaps and
    duplicates before anything runs."""
    if whole:
        samples, t0, rep = bag.read_audio(plan.audio, opts.audio_stamp)
        stream = None
    else:
        stream = BagAudioStream(bag, plan.audio, opts.audio_stamp)
        samples, t0, rep = None, stream.t0_ns, stream.report
    if opts.strict and (rep.gaps or rep.duplicates):
        raise InputError(f"bag {bag.path}, {plan.audio.topic}: --strict refuses the recording: "
                         + "; ".join(rep.lines()[1:]))
    return BagInput(plan, samples, plan.audio.sample_rate, t0, rep, stream=stream)


def load_bag_input(bag: Bag, plan: BagPlan, opts: BagOptions, *, frame_length: int,
                   start: tuple[float, float, float] | None = None,
                   whole: bool = False) -> BagInput:
    """Check the audio and read the poses the plan names; refuse gaps/duplicates with
    ``opts.strict``. The audio is scanned (stamps, length), not read: ``stream`` reads it as the
    chain goes, so the bag must stay open; ``whole`` reads it here instead (--resample)."""
    out = audio_input(bag, plan, opts, whole=whole)
    t0 = out.t0_ns
    fs = plan.audio.sample_rate
    first = frame_length / 2 / fs
    last = (out.frames - frame_length / 2) / fs
    mount2d = np.array(plan.mount.pose2d()) if plan.mount is not None else np.zeros(3)
    tree = bag.tf_tree()
    if plan.poses_from == "tf":
        from soundmap.io.poses import Poses

        series = tree.planar_series(opts.map_frame, opts.base_frame)
        assert series is not None
        stamps, base = series
        t = (stamps - t0) / 1e9
        arr = base if not mount2d.any() else compose2d(base, mount2d)
        if len(t) < 2 or t[0] > first + 1e-9 or t[-1] < last - 1e-9:
            raise InputError(
                f"bag {bag.path}: /tf {opts.map_frame} -> {opts.base_frame} covers t = "
                f"{t[0]:.3f}..{t[-1]:.3f} s but the audio's frames need t = {first:.3f}.."
                f"{last:.3f} s (t counts from the first audio sample's header stamp)")
        out.poses = Poses(t, arr[:, 0], arr[:, 1], wrap(arr[:, 2]))
        return out
    # the particle filter
    # Decoded one message at a time (a long bag's /odom and /scan are not held as messages):
    # odometry as arrays, each scan as its stamp, its ranges (a copy, not a view of the message)
    # and the fields checked below.
    o_ns_list, o_list = [], []
    for _t, m in bag.iter_messages(plan.odom_topic):  # type: ignore[arg-type]
        o_ns_list.append(_ns(m.header.stamp))
        o_list.append(_pose_tr(m.pose.pose).pose2d())
    scans = []
    for _t, m in bag.iter_messages(plan.scan_topic):  # type: ignore[arg-type]
        scans.append((_ns(m.header.stamp), np.array(m.ranges), float(m.angle_increment),
                      float(m.angle_min), float(m.angle_max), float(m.range_min),
                      float(m.range_max)))
    o_ns = np.array(o_ns_list, np.int64)
    o_pose = np.array(o_list, float).reshape(-1, 3)
    del o_ns_list, o_list
    order = np.argsort(o_ns, kind="stable")
    o_ns, o_pose = o_ns[order], o_pose[order]
    o_pose[:, 2] = np.unwrap(o_pose[:, 2])
    s_ns = np.array([sc[0] for sc in scans], np.int64)
    if np.any(np.diff(s_ns) <= 0):
        k = int(np.argmax(np.diff(s_ns) <= 0)) + 1
        raise InputError(f"bag {bag.path}: {plan.scan_topic} header stamps must increase "
                         f"(message {k})")
    if s_ns[0] < o_ns[0] or s_ns[-1] > o_ns[-1]:
        raise InputError(f"bag {bag.path}: {plan.odom_topic} covers "
                         f"{(o_ns[0] - t0) / 1e9:.3f}..{(o_ns[-1] - t0) / 1e9:.3f} s but the "
                         f"scans of {plan.scan_topic} span {(s_ns[0] - t0) / 1e9:.3f}.."
                         f"{(s_ns[-1] - t0) / 1e9:.3f} s")
    if (s_ns[0] - t0) / 1e9 > first + 1e-9:
        raise InputError(f"bag {bag.path}: the first scan of {plan.scan_topic} is at t = "
                         f"{(s_ns[0] - t0) / 1e9:.3f} s, after the first audio frame "
                         f"({first:.3f} s): the filter must start before the audio")
    exact = np.isin(s_ns, o_ns)
    idx = np.searchsorted(o_ns, s_ns)
    rel = (s_ns - o_ns[0]) / 1e9
    orel = (o_ns - o_ns[0]) / 1e9
    od = np.stack([np.interp(rel, orel, o_pose[:, i]) for i in range(3)], axis=1)
    od[exact] = o_pose[np.minimum(idx[exact], len(o_ns) - 1)]
    laser = np.array(plan.laser_mount.pose2d()) if plan.laser_mount is not None else np.zeros(3)
    inc = odometry_increments(od, laser)
    from soundmap.config import LocalizationConfig

    lcfg = LocalizationConfig()
    steps = []
    for k, (_ns_k, ranges, increment, angle_min, angle_max, range_min, range_max) in \
            enumerate(scans):
        r = np.asarray(ranges, float)
        if increment < 0:
            r = r[::-1]
        if k == 0:
            fov = math.degrees(abs(angle_max - angle_min))
            if len(r) != lcfg.laser_rays or abs(fov - lcfg.laser_fov_deg) > 0.01:
                raise InputError(
                    f"bag {bag.path}: {plan.scan_topic} has {len(r)} ranges over {fov:.2f} deg "
                    f"(angle_min/angle_max) but the [localization] config has laser_rays = "
                    f"{lcfg.laser_rays}, laser_fov_deg = {lcfg.laser_fov_deg}: set them to "
                    "the scanner's (--config)")
        bad = ~np.isfinite(r) | (r < range_min) | (r > range_max)
        r = np.where(bad, np.nan, r)
        steps.append(((int(s_ns[k]) - t0) / 1e9, tuple(float(v) for v in inc[k]), r))
    out.steps = steps
    maps = bag.messages(plan.map_topic)  # type: ignore[arg-type]
    if not maps:
        raise InputError(f"bag {bag.path}: {plan.map_topic} has no messages")
    out.occupancy = occupancy_from_msg(maps[-1][1], f"bag {bag.path}, {plan.map_topic}")
    # start pose: --start (base_link in map), else the /tf chain at the first scan
    if start is not None:
        out.start = tuple(compose2d(np.array(start), laser)) if laser.any() else start
    else:
        series = tree.planar_series(opts.map_frame, opts.base_frame)
        if series is not None and series[0][0] <= s_ns[0] <= series[0][-1]:
            stamps, base = series
            k = np.searchsorted(stamps, s_ns[0])
            if stamps[min(k, len(stamps) - 1)] == s_ns[0]:
                b0 = base[k]
            else:
                rs = (stamps - stamps[0]) / 1e9
                b0 = np.array([np.interp((s_ns[0] - stamps[0]) / 1e9, rs, base[:, i])
                               for i in range(3)])
            p = compose2d(b0, laser) if laser.any() else b0
            out.start = (float(p[0]), float(p[1]), float(wrap(p[2])))
            plan.notes.append(f"filter starts at the /tf {opts.map_frame} -> "
                              f"{opts.base_frame} pose of the first scan")
        else:
            plan.notes.append("filter starts from a uniform prior (global localization; "
                              "--start X,Y,TH gives the robot's start pose)")
    # laser pose -> array pose
    rel2 = compose2d(inverse2d(laser), mount2d)
    out.laser_to_array = (0.0, 0.0, 0.0) if np.array_equal(laser, mount2d) else \
        tuple(float(v) for v in rel2)
    return out


def odometry_increments(odom: np.ndarray, laser: np.ndarray) -> np.ndarray:
    """(N, 3) increments (dx, dy, dtheta) of the laser frame since the previous row (row 0:
    zero) from (N, 3) odometry poses of base_link (yaw unwrapped) and the laser's planar
    mounting on base_link: the sensor log of ``run --odometry`` for the same motion."""
    od = compose2d(odom, laser) if np.any(laser) else np.asarray(odom, float)
    inc = compose2d(inverse2d(od[:-1]), od[1:])
    inc = np.vstack([np.zeros(3), inc])
    inc[:, 2] = wrap(inc[:, 2])
    return inc


def occupancy_from_msg(m, where: str):
    """A soundmap OccupancyMap of a nav_msgs/OccupancyGrid (0..100 and -1 as map_server:
    >= 65 occupied, <= 19 free, in between unknown)."""
    from soundmap.robot.maps import OccupancyMap

    info = m.info
    w, h = int(info.width), int(info.height)
    data = np.asarray(m.data, np.int16)
    if w <= 0 or h <= 0 or data.size != w * h:
        raise InputError(f"{where}: data has {data.size} cells but info.width x info.height = "
                         f"{w} x {h}")
    o = _pose_tr(info.origin)
    if abs(o.yaw) > 1e-6:
        raise InputError(f"{where}: info.origin has yaw {math.degrees(o.yaw):.2f} deg; soundmap "
                         "maps must be axis-aligned (yaw 0)")
    cells = np.full(data.shape, -1, np.int8)
    cells[(data >= 0) & (data <= 19)] = 0
    cells[data >= 65] = 100
    # MapMetaData.resolution is a float32: take the shortest decimal it holds (0.1, not
    # 0.10000000149), the number the map_server YAML gave
    resolution = float(str(np.float32(info.resolution)))
    return OccupancyMap(cells.reshape(h, w), resolution, (o.translation[0], o.translation[1]))
