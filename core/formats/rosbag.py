"""ROS 1 and ROS 2 bags (rosbags: pure Python, no ROS install): navigation, stereo images, calibration, lever arms.

A dive is one bag or several (nav.files: `.bag` files, ROS 2 bag folders with metadata.yaml); dive.yaml's `ros`
section says which topic is which sensor (core.dive_spec.RosTopics; `seafloor init` picks them by message type):

    dvl        geometry_msgs/TwistWithCovarianceStamped | TwistStamped   velocity in the DVL's frame (m/s)
    altitude   sensor_msgs/Range                                         the DVL's altitude (m)
    depth      sensor_msgs/FluidPressure                                 Pa; depth = (p - p_surface) / (rho g)
    attitude   sensor_msgs/Imu                                           orientation, world ENU <- IMU frame
    usbl, gps  sensor_msgs/NavSatFix | geometry_msgs/PoseWithCovarianceStamped (local ENU at the dive origin)
    images     sensor_msgs/Image | CompressedImage                       left and right topics
    calib      sensor_msgs/CameraInfo                                    left and right; baseline from P_right
    /tf_static tf2_msgs/TFMessage                                        lever arms from ros.base_frame

ROS axes (REP-103/105) are x forward, y left, z up for bodies and sensors and ENU for the world; seafloor's are
x forward, y starboard, z down and NED. F = diag(1, -1, -1) maps one body convention to the other, so a sensor
reading v becomes F v and a mounting base_T_sensor becomes F base_T_sensor F (camera optical frames are already
OpenCV's: F base_T_optical). World ENU -> NED swaps x and y and negates z.

Times are the messages' header stamps. Bad input follows the ACFR readers' rules: a message that cannot be
decoded, has a zero stamp or non-finite values, or a NavSatFix without a fix, is skipped and counted with its
topic and index (`bag:topic#index`); duplicate and backwards stamps are counted; a topic most of whose messages are
bad is unreadable (SensorDataError), as is a mapped topic of the wrong type or one the bag lacks.

Images stay in the bag: an image is named `<topic without the leading />/<log time ns>.img` inside the bag path
(`Dive.image_path` joins it to images.folder, the bag), and `read_bag_image` decodes that one message with the bag's
index (core.image_source dispatches to it).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.errors import CalibrationError, DiveLayoutError, SensorDataError
from core.measurements import (DepthSamples, DvlSamples, GpsFixes, ImagePairs, NavMeasurements,
                               ReadReport, UsblFixes)

logger = logging.getLogger(__name__)

F = np.diag([1.0, -1.0, -1.0])
"""ROS body axes (x fwd, y left, z up) <-> seafloor's (x fwd, y starboard, z down); its own inverse."""
NED_R_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
GRAVITY_MPS2 = 9.80665
IMAGE_SUFFIX = ".img"

TYPES = {
    "dvl": ("geometry_msgs/msg/TwistWithCovarianceStamped", "geometry_msgs/msg/TwistStamped"),
    "altitude": ("sensor_msgs/msg/Range",),
    "depth": ("sensor_msgs/msg/FluidPressure",),
    "attitude": ("sensor_msgs/msg/Imu",),
    "usbl": ("sensor_msgs/msg/NavSatFix", "geometry_msgs/msg/PoseWithCovarianceStamped"),
    "gps": ("sensor_msgs/msg/NavSatFix",),
    "image_left": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "image_right": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "camera_info_left": ("sensor_msgs/msg/CameraInfo",),
    "camera_info_right": ("sensor_msgs/msg/CameraInfo",),
}
"""The message types each dive.yaml `ros` entry may have (ROS 2 spelling; ROS 1's `pkg/Type` is normalised)."""
REQUIRED = ("dvl", "depth", "attitude")
MAX_BAD_FRACTION = 0.5
"""A topic with more bad messages than this fraction is unreadable."""


def is_bag(path: str | os.PathLike) -> bool:
    """A ROS 1 .bag file, a ROS 2 bag folder (metadata.yaml), or a lone ROS 2 .mcap / .db3 file."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.is_file() and p.suffix in (".bag", ".mcap", ".db3")


def _norm_type(msgtype: str) -> str:
    """ROS 1 `sensor_msgs/Imu` -> ROS 2 `sensor_msgs/msg/Imu` (rosbags names ROS 1 types the ROS 2 way already)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def ros1_typestore():
    """ROS 1 (Noetic) message definitions, as a ROS 1 vehicle's bags carry them (CameraInfo's D K R P, Header's
    seq), with tf2_msgs/TFMessage, which rosbags' Noetic store lacks: for writing ROS 1 bags."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def open_bags(paths) -> "object":
    """An opened rosbags AnyReader over the bags (the caller closes it); DiveLayoutError naming a bag it cannot
    open."""
    from rosbags.highlevel import AnyReader

    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
    for p in paths:
        if not p.exists():
            raise DiveLayoutError(f"{p}: no such bag (dive.yaml nav.files)")
    kinds = {p.suffix == ".bag" for p in paths}
    if len(kinds) > 1:  # rosbags reads ROS 1 bags or ROS 2 bags together, not a mix
        raise DiveLayoutError(f"{', '.join(map(str, paths))}: a mix of ROS 1 (.bag) and ROS 2 bags; name bags of "
                              "one kind in dive.yaml nav.files")
    reader = AnyReader(paths, default_typestore=typestore())
    try:
        reader.open()
    except Exception as e:  # noqa: BLE001 - rosbags raises its own errors for every kind of bad bag
        raise DiveLayoutError(f"{', '.join(map(str, paths))}: not a readable ROS bag ({type(e).__name__}: {e})") \
            from None
    return reader


def messages(reader, connections=(), start=None, stop=None):
    """reader.messages(...), with a damaged bag (a chunk or record rosbags cannot parse) turned into a
    SensorDataError naming the bags and how far the read got: the container itself is broken, so nothing after
    that point can be trusted (a bad message inside a sound container is the caller's to count)."""
    n = 0
    it = reader.messages(connections=connections, start=start, stop=stop)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as e:  # noqa: BLE001 - rosbags' errors for damaged bags have no common base
            names = ", ".join(str(p) for p in getattr(reader, "paths", [])) or "bag"
            raise SensorDataError(f"{names}: damaged bag after {n} messages ({type(e).__name__}: {e})") from None
        n += 1
        yield item


# ------------------------------------------------------------------------------------------------ inventory

@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    count: int
    stamps_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # log times, for rates and gaps
    frame_id: str = ""


def bag_inventory(paths, with_stamps: bool = True) -> list[TopicInfo]:
    """Every topic of the bags: type, message count, and (with_stamps) the log times of its messages, read from the
    bag's index without decoding a message (plus one decoded message per topic for its frame_id)."""
    reader = open_bags(paths)
    try:
        by_topic: dict[str, TopicInfo] = {}
        for c in reader.connections:
            t = by_topic.setdefault(c.topic, TopicInfo(c.topic, _norm_type(c.msgtype), 0))
            t.count += c.msgcount
        if with_stamps:
            stamps: dict[str, list[int]] = {k: [] for k in by_topic}
            first: dict[str, bytes] = {}
            for c, t_ns, raw in messages(reader):
                stamps[c.topic].append(t_ns)
                if c.topic not in first:
                    first[c.topic] = raw
                    try:
                        msg = reader.deserialize(raw, c.msgtype)
                        by_topic[c.topic].frame_id = str(getattr(getattr(msg, "header", None), "frame_id", ""))
                    except Exception:  # noqa: BLE001 - a bad first message only loses the frame name
                        pass
            for k, v in stamps.items():
                by_topic[k].stamps_s = np.sort(np.asarray(v, dtype=np.int64)) * 1e-9
        return sorted(by_topic.values(), key=lambda t: t.topic)
    finally:
        reader.close()


def guess_topics(inventory: list[TopicInfo]) -> tuple[dict[str, str], list[str]]:
    """{ros entry: topic} chosen by message type (and left/right, usbl/gps in the names), with a note per choice
    that was a guess (for dive.yaml's REVIEW comments)."""
    notes: list[str] = []
    out: dict[str, str] = {}

    def of(types: tuple[str, ...]) -> list[str]:
        return [t.topic for t in inventory if t.msgtype in types and t.count > 0]

    for key in ("dvl", "altitude", "depth", "attitude"):
        cands = of(TYPES[key])
        if cands:
            out[key] = cands[0]
            if len(cands) > 1:
                notes.append(f"{key}: {len(cands)} candidate topics ({', '.join(cands)}); took {cands[0]}, REVIEW")
    fixes = of(("sensor_msgs/msg/NavSatFix",))
    poses = of(("geometry_msgs/msg/PoseWithCovarianceStamped",))
    usbl = [t for t in fixes + poses if "usbl" in t.lower()]
    gps = [t for t in fixes if any(w in t.lower() for w in ("gps", "gnss"))]
    if usbl:
        out["usbl"] = usbl[0]
    elif poses:
        out["usbl"] = poses[0]
        notes.append(f"usbl: {poses[0]} (a PoseWithCovarianceStamped without 'usbl' in its name), REVIEW")
    if gps:
        out["gps"] = gps[0]
    rest = [t for t in fixes if t not in out.values()]
    if rest and "usbl" not in out:
        out["usbl"] = rest[0]
        notes.append(f"usbl: {rest[0]} (a NavSatFix without 'usbl' or 'gps' in its name), REVIEW")
    for kind, types in (("image", TYPES["image_left"]), ("camera_info", TYPES["camera_info_left"])):
        cands = of(types)
        left = [t for t in cands if "left" in t.lower()]
        right = [t for t in cands if "right" in t.lower()]
        if left and right:
            out[f"{kind}_left"], out[f"{kind}_right"] = left[0], right[0]
        elif len(cands) >= 2:
            out[f"{kind}_left"], out[f"{kind}_right"] = cands[0], cands[1]
            notes.append(f"{kind}: took {cands[0]} as the left camera and {cands[1]} as the right (no left/right in "
                         "the names), REVIEW")
    return out, notes


# ------------------------------------------------------------------------------------------------ TF lever arms

def _quat_to_R(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("zero or non-finite quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_static_tf(reader, report: ReadReport | None = None) -> dict[str, tuple[str, np.ndarray]]:
    """child frame -> (parent frame, parent_T_child 4x4) from every /tf_static message."""
    out: dict[str, tuple[str, np.ndarray]] = {}
    conns = [c for c in reader.connections if c.topic == "/tf_static"]
    for i, (c, _, raw) in enumerate(messages(reader, connections=conns)):
        try:
            msg = reader.deserialize(raw, c.msgtype)
            for tr in msg.transforms:
                T = np.eye(4)
                q = tr.transform.rotation
                T[:3, :3] = _quat_to_R(q.x, q.y, q.z, q.w)
                v = tr.transform.translation
                T[:3, 3] = (v.x, v.y, v.z)
                if not np.all(np.isfinite(T)):
                    raise ValueError("non-finite transform")
                out[tr.child_frame_id.lstrip("/")] = (tr.header.frame_id.lstrip("/"), T)
        except Exception as e:  # noqa: BLE001 - one bad TF message is counted, the others still serve
            if report is not None:
                report.add("malformed /tf_static message (skipped)", f"/tf_static#{i} ({type(e).__name__})")
    return out


def frame_in_base(tf: dict, base: str, frame: str) -> np.ndarray | None:
    """base_T_frame (ROS axes) by chaining static transforms, or None when the frame does not reach the base."""
    frame, base = frame.lstrip("/"), base.lstrip("/")
    T = np.eye(4)
    seen = set()
    while frame != base:
        if frame not in tf or frame in seen:
            return None
        seen.add(frame)
        parent, P = tf[frame]
        T = P @ T
        frame = parent
    return T


def lever_arm_from_tf(base_T_frame: np.ndarray, optical: bool = False) -> list[float]:
    """dive.yaml's [x, y, z, roll, pitch, yaw] of a ROS sensor frame (optical: a camera's optical frame, whose axes
    are OpenCV's already)."""
    from core.frames import matrix_to_rpy

    R = F @ base_T_frame[:3, :3] @ (np.eye(3) if optical else F)
    t = F @ base_T_frame[:3, 3]
    return [round(float(v), 6) + 0.0 for v in t] + [round(float(np.degrees(a)), 6) + 0.0 for a in matrix_to_rpy(R)]


def tf_from_lever_arm(arm, optical: bool = False) -> np.ndarray:
    """The inverse of lever_arm_from_tf: base_T_frame in ROS axes (the writers' static TF)."""
    from core.frames import lever_arm_pose

    T = lever_arm_pose(arm[:3], arm[3:])
    out = np.eye(4)
    out[:3, :3] = F @ T[:3, :3] @ (np.eye(3) if optical else F)
    out[:3, 3] = F @ T[:3, 3]
    return out


def lever_arms_from_bag(paths, topics: dict[str, str], base: str = "base_link") -> tuple[dict[str, list], list[str]]:
    """dive.yaml lever arms from a bag's static TF and the frame_id of each sensor topic's first message.
    Returns ({body_T_<sensor>: [x, y, z, r, p, y]}, notes)."""
    notes: list[str] = []
    arms: dict[str, list] = {}
    reader = open_bags(paths)
    try:
        tf = read_static_tf(reader)
        if not tf:
            return arms, ["no /tf_static in the bag: lever arms left at their defaults, REVIEW"]
        frames: dict[str, str] = {}
        for key, topic in topics.items():
            conns = [c for c in reader.connections if c.topic == topic]
            for c, _, raw in messages(reader, connections=conns):
                try:
                    frames[key] = str(reader.deserialize(raw, c.msgtype).header.frame_id).lstrip("/")
                except Exception:  # noqa: BLE001
                    pass
                break
    finally:
        reader.close()
    for arm, key, optical in (("body_T_dvl", "dvl", False), ("body_T_depth", "depth", False),
                              ("body_T_attitude", "attitude", False), ("body_T_usbl", "usbl", False),
                              ("body_T_cam_left", "image_left", True)):
        frame = frames.get(key)
        if not frame:
            continue
        T = frame_in_base(tf, base, frame)
        if T is None:
            notes.append(f"{arm}: frame {frame!r} of {topics[key]} is not linked to {base!r} in /tf_static; "
                         "default kept, REVIEW")
            continue
        arms[arm] = lever_arm_from_tf(T, optical)
        notes.append(f"{arm}: /tf_static {base} -> {frame}")
    return arms, notes


# ------------------------------------------------------------------------------------------------ navigation

def _stamp(msg) -> float:
    s = msg.header.stamp
    return float(s.sec) + float(s.nanosec) * 1e-9


class _Bad(Exception):
    pass


class _Skip(Exception):
    """A sound message that carries no reading (a NavSatFix without a fix): counted under its reason, not bad."""


def _finite(*vals: float) -> None:
    if not all(math.isfinite(v) for v in vals):
        raise _Bad("non-finite value")


def _sort_dedupe(rows: list, label: str, report: ReadReport, where: str = "") -> np.ndarray:
    """Rows (stamp, ...) in bag order -> sorted by stamp; backwards (vs the previous) and repeated stamps counted
    (at `where`, the bag and topic)."""
    if not rows:
        return np.zeros((0, 1))
    a = np.asarray(rows, dtype=float)
    back = int(np.sum(np.diff(a[:, 0]) < 0))
    for _ in range(back):
        report.add(f"backwards stamp ({label})", where or label)
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.r_[True, np.diff(a[:, 0]) > 0]
    for _ in range(int((~keep).sum())):
        report.add(f"duplicate stamp ({label})", where or label)
    return a[keep]


def _connections(reader, topic: str, key: str, required: bool) -> list:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        if required:
            have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
            raise SensorDataError(f"ros.{key}: topic {topic!r} is not in the bag (topics: {have})")
        return []
    for c in conns:
        if _norm_type(c.msgtype) not in TYPES[key]:
            raise SensorDataError(f"ros.{key}: topic {topic} holds {c.msgtype}, expected "
                                  f"{' or '.join(TYPES[key])}")
    return conns


def _read_topic(reader, conns, topic: str, parse, report: ReadReport, bag: str) -> list:
    """parse(msg, msgtype) -> a row, for each message; bad messages counted; SensorDataError when most are bad."""
    rows, n, bad, first = [], 0, 0, ""
    for c, t_ns, raw in messages(reader, connections=conns):
        where = f"{bag}:{topic}#{n}"
        n += 1
        try:
            msg = reader.deserialize(raw, c.msgtype)
            row = parse(msg, _norm_type(c.msgtype))
        except _Skip as e:
            report.add(str(e), where)
            continue
        except Exception as e:  # noqa: BLE001 - a message rosbags cannot decode is as bad as one with bad values
            bad += 1
            report.add(f"malformed {_norm_type(c.msgtype).rsplit('/', 1)[-1]} message ({topic})", where)
            first = first or f"#{n - 1}: {e}"
            continue
        if row is not None:
            rows.append(row)
    if n and bad > MAX_BAD_FRACTION * n:
        raise SensorDataError(f"{bag}:{topic}: unreadable: {bad} of {n} messages are malformed (first {first})")
    return rows


def read_rosbag_nav(paths, spec) -> tuple[NavMeasurements, ReadReport]:
    """The navigation and image pairs of a bag dive as dive.yaml's `ros` section maps them (see the module doc)."""
    from core.formats.acfr_raw import RawReadOptions, attitude_from_degrees
    from core.formats.oplab import nearest_within
    from core.frames import matrix_to_rpy

    opt = RawReadOptions.from_spec(spec)
    off = opt.time_offsets_s
    ros = spec.ros
    paths = [Path(p) for p in paths]
    bag = ", ".join(p.name for p in paths)
    report = ReadReport()
    for key in REQUIRED:
        if not getattr(ros, key):
            raise DiveLayoutError(f"dive.yaml ros.{key}: no topic named (expected one of type "
                                  f"{' or '.join(TYPES[key])})")
    reader = open_bags(paths)
    try:
        def twist(msg, mt):
            tw = msg.twist.twist if mt.endswith("WithCovarianceStamped") else msg.twist
            v = F @ np.array([tw.linear.x, tw.linear.y, tw.linear.z], dtype=float)
            t = _stamp(msg)
            if t <= 0:
                raise _Bad("zero stamp")
            return (t, *v, float(np.all(np.isfinite(v))))

        dvl = _sort_dedupe(_read_topic(reader, _connections(reader, ros.dvl, "dvl", True), ros.dvl, twist, report,
                                       bag), "DVL", report, f"{bag}:{ros.dvl}").reshape(-1, 5)
        for _ in range(int(np.sum(dvl[:, 4] == 0))):
            report.add("DVL message without a finite velocity (kept as invalid)", ros.dvl)
        alt = np.full(len(dvl), np.nan)
        if ros.altitude:
            def rng(msg, mt):
                r, t = float(msg.range), _stamp(msg)
                if t <= 0:
                    raise _Bad("zero stamp")
                if not (math.isfinite(r) and msg.min_range <= r <= msg.max_range) or r <= 0:
                    return (t, math.nan)  # out of range: no altitude, as ACFR's alt:0
                return (t, r)

            conns = _connections(reader, ros.altitude, "altitude", False)
            a = _sort_dedupe(_read_topic(reader, conns, ros.altitude, rng, report, bag), "altitude",
                             report, f"{bag}:{ros.altitude}").reshape(-1, 2)
            alt = nearest_within(a[:, 0], a[:, 1], dvl[:, 0], 0.005)  # a DVL reports both at once
        valid = dvl[:, 4] > 0
        dvl_s = DvlSamples(dvl[:, 0] + off.get("dvl", 0.0), np.where(valid[:, None], dvl[:, 1:4], np.nan),
                           alt, valid)

        rho_g = float(ros.water_density_kgm3) * GRAVITY_MPS2

        def pressure(msg, mt):
            p, t = float(msg.fluid_pressure), _stamp(msg)
            _finite(p)
            if t <= 0:
                raise _Bad("zero stamp")
            return (t, (p - float(ros.surface_pressure_pa)) / rho_g)

        d = _sort_dedupe(_read_topic(reader, _connections(reader, ros.depth, "depth", True), ros.depth, pressure,
                                     report, bag), "depth", report, f"{bag}:{ros.depth}").reshape(-1, 2)
        depth = DepthSamples(d[:, 0] + off.get("depth", 0.0), d[:, 1].copy())

        def imu(msg, mt):
            q = msg.orientation
            if msg.orientation_covariance[0] == -1:
                raise _Bad("orientation_covariance[0] = -1: the IMU gives no orientation")
            R = NED_R_ENU @ _quat_to_R(q.x, q.y, q.z, q.w) @ F
            r, p, h = matrix_to_rpy(R)
            t = _stamp(msg)
            if t <= 0:
                raise _Bad("zero stamp")
            return (t, math.degrees(r), math.degrees(p), math.degrees(h))

        a = _sort_dedupe(_read_topic(reader, _connections(reader, ros.attitude, "attitude", True), ros.attitude, imu,
                                     report, bag), "attitude", report, f"{bag}:{ros.attitude}").reshape(-1, 4)
        a[:, 0] += off.get("attitude", 0.0)
        attitude = attitude_from_degrees(a, "ros_imu", None)

        usbl = gps = None
        frame = opt.local_frame

        def fix(msg, mt):
            t = _stamp(msg)
            if t <= 0:
                raise _Bad("zero stamp")
            if mt.endswith("NavSatFix"):
                if msg.status.status < 0:
                    raise _Skip("NavSatFix without a fix (skipped)")
                _finite(msg.latitude, msg.longitude, msg.altitude)
                n, e = frame.to_north_east(np.array([msg.latitude]), np.array([msg.longitude]))
                return (t, float(n[0]), float(e[0]), -float(msg.altitude))
            p = msg.pose.pose.position
            _finite(p.x, p.y, p.z)
            return (t, float(p.y), float(p.x), -float(p.z))

        if ros.usbl:
            conns = _connections(reader, ros.usbl, "usbl", False)
            u = _sort_dedupe(_read_topic(reader, conns, ros.usbl, fix, report, bag), "USBL",
                             report, f"{bag}:{ros.usbl}").reshape(-1, 4)
            if conns and len(u):
                m = len(u)
                usbl = UsblFixes(u[:, 0] + off.get("usbl", 0.0), u[:, 1:4].copy(), np.full((m, 2), np.nan),
                                 np.full(m, np.nan), np.full(m, np.nan))
            elif not conns:
                report.add("ros.usbl topic not in the bag (no USBL)", ros.usbl)
        if ros.gps:
            conns = _connections(reader, ros.gps, "gps", False)
            g = _sort_dedupe(_read_topic(reader, conns, ros.gps, fix, report, bag), "GPS",
                             report, f"{bag}:{ros.gps}").reshape(-1, 4)
            if conns and len(g):
                gps = GpsFixes(g[:, 0] + off.get("gps", 0.0), g[:, 1:3].copy())
        images = None
        if ros.image_left and ros.image_right:
            images = _read_image_pairs(reader, ros, spec, report, bag)
    finally:
        reader.close()
    return NavMeasurements(dvl_s, depth, attitude, usbl, gps, images, report), report


def _read_image_pairs(reader, ros, spec, report: ReadReport, bag: str) -> ImagePairs:
    """Left and right image messages paired by header stamp (within images.max_pair_dt_s), as ACFR pairs are; the
    names point into the bag (module doc). Unpaired images are counted."""
    from core.formats.acfr_images import pair_images

    stamps: dict[str, float] = {}
    real: dict[str, str] = {}
    seen: set[str] = set()
    off = spec.time_offsets_s.images
    for side, topic, key in (("L", ros.image_left, "image_left"), ("R", ros.image_right, "image_right")):
        conns = _connections(reader, topic, key, True)

        # the header alone would do, but rosbags decodes whole messages (an Image's bytes stay a view)
        n = 0
        for c, t_ns, raw in messages(reader, connections=conns):
            where = f"{bag}:{topic}#{n}"
            n += 1
            try:
                t = _stamp(reader.deserialize(raw, c.msgtype))
                if t <= 0:
                    raise _Bad("zero stamp")
            except Exception:  # noqa: BLE001 - a message rosbags cannot decode, or without a stamp
                report.add(f"malformed image message ({topic})", where)
                continue
            name = f"{topic.lstrip('/')}/{t_ns}{IMAGE_SUFFIX}"
            if name in seen:
                report.add(f"duplicate image message ({topic})", where)
                continue
            seen.add(name)
            surrogate = f"{len(stamps)}_{side}.x"
            stamps[surrogate] = t + off
            real[surrogate] = name
    pairs, unpaired = pair_images(list(stamps), spec.images.max_pair_dt_s, stamps_s=stamps)
    for s in unpaired:
        report.add("unpaired image", real[s])
    return ImagePairs(pairs.stamp_s, [real[s] for s in pairs.left], [real[s] for s in pairs.right])


# ------------------------------------------------------------------------------------------------ calibration

def _camera_info(reader, topic: str, key: str):
    conns = _connections(reader, topic, key, True)
    for c, _, raw in messages(reader, connections=conns):
        try:
            return reader.deserialize(raw, c.msgtype)
        except Exception as e:  # noqa: BLE001
            raise CalibrationError(f"{topic}: the first CameraInfo message cannot be decoded ({e})") from None
    raise CalibrationError(f"{topic}: no CameraInfo message")


def read_camera_info_calibration(paths, ros):
    """StereoCalibration from the first left and right CameraInfo messages.

    K and D are each camera's own; R (rectification) and P (projection) give the extrinsics: with rect_R_cam = R,
    the rectified frames are parallel and the right one sits at -P_right[0, 3] / P_right[0, 0] along x, so
    right_R_left = R_right^T R_left and right_t_left = R_right^T (P_right[0, 3] / fx', P_right[1, 3] / fy', 0)."""
    from core.camera import StereoCalibration
    from core.formats.calib_checks import check_stereo

    reader = open_bags(paths)
    try:
        msgs = [_camera_info(reader, getattr(ros, f"camera_info_{s}"), f"camera_info_{s}") for s in ("left", "right")]
    finally:
        reader.close()
    parts = {}
    for side, m in zip(("left", "right"), msgs):
        def f(name, m=m):  # ROS 2 spells the matrices k r p d, ROS 1 K R P D
            return np.asarray(getattr(m, name, None) if hasattr(m, name) else getattr(m, name.upper()), float)

        K, R, P = f("k").reshape(3, 3), f("r").reshape(3, 3), f("p").reshape(3, 4)
        D = np.zeros(5)
        d = f("d").ravel()
        if m.distortion_model not in ("plumb_bob", "rational_polynomial", "") and len(d):
            raise CalibrationError(f"{getattr(ros, f'camera_info_{side}')}: distortion model "
                                   f"{m.distortion_model!r} is not supported (expected plumb_bob)")
        if len(d) > 5 and np.any(d[5:] != 0):
            raise CalibrationError(f"{getattr(ros, f'camera_info_{side}')}: rational_polynomial k4-k6 are not "
                                   "supported (seafloor's camera model is k1 k2 p1 p2 k3)")
        D[: min(5, len(d))] = d[:5]
        if not m.width or not m.height:
            raise CalibrationError(f"{getattr(ros, f'camera_info_{side}')}: width/height are 0")
        if np.allclose(R, 0):
            R = np.eye(3)
        parts[side] = (K, D, R, P, (int(m.width), int(m.height)))
    (Kl, Dl, Rl, Pl, sl), (Kr, Dr, Rr, Pr, sr) = parts["left"], parts["right"]
    if Pr[0, 0] == 0 or Pr[1, 1] == 0:
        raise CalibrationError(f"{ros.camera_info_right}: projection matrix P has a zero focal length")
    t_rect = np.array([Pr[0, 3] / Pr[0, 0], Pr[1, 3] / Pr[1, 1], 0.0])
    right_R_left = Rr.T @ Rl
    right_t_left = Rr.T @ t_rect
    where = f"{ros.camera_info_left} / {ros.camera_info_right}"
    shaped = {"left.K": Kl, "right.K": Kr, "left.R": Rl, "right.R": Rr, "t": right_t_left}
    check_stereo(where, shaped, labels={"left.K": "left K", "right.K": "right K", "left.R": "left R",
                                        "right.R": "right R", "t": "right P (baseline)"},
                 rotations=["left.R", "right.R"])
    return StereoCalibration(sl, Kl, Dl, Kr, Dr, right_R_left, right_t_left,
                             image_size_right=None if sr == sl else sr)


def camera_info_messages(calib) -> tuple[dict, dict]:
    """The CameraInfo fields (k, d, r, p, width, height) of a StereoCalibration's left and right cameras, rectified
    with cv2.stereoRectify (the inverse of read_camera_info_calibration; used by the writers)."""
    from core.formats.acfr_calib import rectify

    R1, R2, P1, P2, _ = rectify(calib)
    size_r = calib.image_size_right or calib.image_size
    out = []
    for K, D, R, P, size in ((calib.K_left, calib.dist_left, R1, P1, calib.image_size),
                             (calib.K_right, calib.dist_right, R2, P2, size_r)):
        out.append({"k": np.asarray(K, float).ravel(), "d": np.asarray(D, float).ravel()[:5],
                    "r": np.asarray(R, float).ravel(), "p": np.asarray(P, float).ravel(),
                    "width": int(size[0]), "height": int(size[1])})
    return out[0], out[1]


# ------------------------------------------------------------------------------------------------ images

_OPEN: dict[str, object] = {}
_CONNS: dict[tuple[str, str], list] = {}


def bag_image_ref(path: str | os.PathLike) -> tuple[Path, str, int] | None:
    """(bag, topic, log time ns) of an image name inside a bag (`<bag>/<topic>/<ns>.img`), else None."""
    p = str(path)
    if not p.endswith(IMAGE_SUFFIX):
        return None
    head, _, stem = p[: -len(IMAGE_SUFFIX)].rpartition("/")
    if not stem.isdigit():
        return None
    cur = Path(head)
    parts: list[str] = []
    while cur != cur.parent:
        if is_bag(cur):
            return cur, "/" + "/".join(reversed(parts)), int(stem)
        parts.append(cur.name)
        cur = cur.parent
    return None


def read_bag_image(path: str | os.PathLike) -> np.ndarray:
    """The image a bag name points at, as cv2.imread(IMREAD_UNCHANGED) would give its file: uint8/uint16, grey
    (H, W) or BGR (H, W, 3). SensorDataError naming the bag, topic and time when it cannot be had."""
    ref = bag_image_ref(path)
    if ref is None:
        raise SensorDataError(f"{path}: not an image inside a ROS bag")
    bag, topic, t_ns = ref
    key = str(bag)
    reader = _OPEN.get(key)
    if reader is None:
        reader = _OPEN[key] = open_bags([bag])
    conns = _CONNS.get((key, topic))
    if conns is None:
        conns = _CONNS[(key, topic)] = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise SensorDataError(f"{bag}:{topic}: no such image topic in the bag")
    for c, t, raw in messages(reader, connections=conns, start=t_ns, stop=t_ns + 1):
        if t != t_ns:
            continue
        try:
            msg = reader.deserialize(raw, c.msgtype)
            return decode_image(msg, _norm_type(c.msgtype))
        except SensorDataError as e:
            raise SensorDataError(f"{bag}:{topic}@{t_ns}: {e}") from None
        except Exception as e:  # noqa: BLE001 - an undecodable message is the image's problem
            raise SensorDataError(f"{bag}:{topic}@{t_ns}: cannot decode the image message ({e})") from None
    raise SensorDataError(f"{bag}:{topic}: no image message at log time {t_ns} ns")


_ENCODINGS = {"mono8": (np.uint8, 1), "mono16": (np.uint16, 1), "8UC1": (np.uint8, 1), "16UC1": (np.uint16, 1),
              "bgr8": (np.uint8, 3), "rgb8": (np.uint8, 3), "bgra8": (np.uint8, 4), "rgba8": (np.uint8, 4),
              "8UC3": (np.uint8, 3), "bgr16": (np.uint16, 3), "rgb16": (np.uint16, 3), "16UC3": (np.uint16, 3)}


def decode_image(msg, msgtype: str) -> np.ndarray:
    """A sensor_msgs Image (raw) or CompressedImage (png/jpeg/tiff) as cv2.imread would give the file."""
    import cv2

    if msgtype.endswith("CompressedImage"):
        img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SensorDataError(f"compressed image ({msg.format!r}) cannot be decoded")
        return img
    enc = str(msg.encoding)
    if enc.startswith("bayer_"):
        dtype, ch = (np.uint16, 1) if enc.endswith("16") else (np.uint8, 1)
    elif enc in _ENCODINGS:
        dtype, ch = _ENCODINGS[enc]
    else:
        raise SensorDataError(f"image encoding {enc!r} is not supported (mono8/16, bayer_*8/16, rgb8, bgr8, ...)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch * item or len(data) < h * step:
        raise SensorDataError(f"image message of {len(data)} bytes does not hold {w}x{h} {enc} (step {step})")
    rows = data[: h * step].reshape(h, step)[:, : w * ch * item]
    img = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    img = img.astype(dtype, copy=False).reshape(h, w, ch) if ch > 1 else img.astype(dtype, copy=False).reshape(h, w)
    if enc.startswith("rgb"):
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif enc.startswith("rgba"):
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA)
    return img


def image_encoding_for(img: np.ndarray, bayer: str | None) -> str:
    """The sensor_msgs/Image encoding of an image as stored (the writers')."""
    bits = 16 if img.dtype == np.uint16 else 8
    if img.ndim == 2:
        return f"bayer_{bayer.lower()}{bits}" if bayer else f"mono{bits}"
    return f"bgr{bits}"
