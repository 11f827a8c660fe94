"""Write a dive (any layout seafloor reads, e.g. a simulated ACFR one) as a ROS 1 or ROS 2 bag dive folder.

    <out>/<name>/               ROS 2 bag folder (metadata.yaml + .mcap or .db3), or <out>/<name>.bag (ROS 1)
        /dvl/twist              geometry_msgs/TwistWithCovarianceStamped  DVL frame `dvl_link` (NaN velocity: no lock)
        /dvl/altitude           sensor_msgs/Range                         +inf when the DVL gave no altitude
        /depth/pressure         sensor_msgs/FluidPressure                 Pa (surface + rho g depth)
        /imu/data               sensor_msgs/Imu                           orientation only (ENU <- imu_link)
        /usbl/fix               sensor_msgs/NavSatFix                     altitude = minus depth
        /gps/fix                sensor_msgs/NavSatFix                     when the dive has GPS fixes
        /origin                 sensor_msgs/NavSatFix                     one message: the dive's origin
        /stereo/{left,right}/image_raw    sensor_msgs/Image (bayer_rggb16 / mono16 as the files hold them)
        /stereo/{left,right}/camera_info  sensor_msgs/CameraInfo, one per image
        /tf_static              tf2_msgs/TFMessage: base_link -> each sensor frame (the dive's lever arms)
    <out>/truth/                copied from the source dive (simulated dives), so that `seafloor evaluate` works;
                                image_classes.csv then names the left images as the bag does

Axes and conventions are those core.formats.rosbag reads (REP-103/105); the bag holds every reading of the
source dive, at its stamps, so processing the bag must give what processing the source gives.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
from pathlib import Path

import numpy as np

from core.errors import DiveLayoutError

logger = logging.getLogger(__name__)

DENSITY_KGM3 = 1025.0
SURFACE_PA = 101325.0
TOPICS = {"dvl": "/dvl/twist", "altitude": "/dvl/altitude", "depth": "/depth/pressure", "attitude": "/imu/data",
          "usbl": "/usbl/fix", "gps": "/gps/fix", "image_left": "/stereo/left/image_raw",
          "image_right": "/stereo/right/image_raw", "camera_info_left": "/stereo/left/camera_info",
          "camera_info_right": "/stereo/right/camera_info"}
FRAMES = {"dvl": "dvl_link", "depth": "depth_link", "attitude": "imu_link", "usbl": "usbl_link",
          "cam_left": "camera_left_optical", "cam_right": "camera_right_optical"}


def _time(ts, t: float):
    sec = math.floor(t)
    ns = int(round((t - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return ts.types["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=ns)


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _header(ts, t: float, frame: str):
    H = ts.types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in H.__dataclass_fields__ else {}  # ROS 1's header has a sequence number
    return H(stamp=_time(ts, t), frame_id=frame, **extra)


def _camera_info(ts, **kw):
    """A CameraInfo in the typestore's spelling: ROS 1 names the matrices D K R P, ROS 2 d k r p."""
    C = ts.types["sensor_msgs/msg/CameraInfo"]
    fields = C.__dataclass_fields__
    return C(**{(k.upper() if k in "dkrp" and k not in fields else k): v for k, v in kw.items()})


def _quat(ts, R: np.ndarray):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return ts.types["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))


def _vec(ts, v):
    return ts.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def dive_messages(dive_root: Path, spec, ts, read_image=None):
    """(topic, msgtype, log time ns, message) of every reading of a dive, sorted by time: the bag's content.
    `read_image(path)`: the pixels of an image file as stored (default cv2.imread); a pair whose images are not on
    disk is left out (counted in the log)."""
    from core.formats.acfr_images import parse_acfr_image_name
    from core.formats.load import load_calibration, load_nav
    from core.formats.rosbag import F, NED_R_ENU, GRAVITY_MPS2, camera_info_messages, image_encoding_for, \
        tf_from_lever_arm
    from core.frames import rpy_to_matrix_batch
    from core.geo import LocalFrame

    T = ts.types
    nav = load_nav(dive_root, spec)
    calib = load_calibration(dive_root, spec)
    frame = LocalFrame(spec.origin.latitude_deg, spec.origin.longitude_deg)
    out: list[tuple[str, str, int, object, int]] = []  # (topic, type, ns, msg, order)
    d = nav.dvl
    for t, v, a, ok in zip(d.stamp_s, d.velocity_body_mps, d.altitude_m, d.valid):
        vr = F @ v if ok and np.all(np.isfinite(v)) else np.full(3, np.nan)
        cov = np.zeros(36)
        cov[[0, 7, 14]] = 1e-4
        tw = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(ts, vr), angular=_vec(ts, (0, 0, 0))), covariance=cov)
        out.append((TOPICS["dvl"], "geometry_msgs/msg/TwistWithCovarianceStamped", _ns(t),
                    T["geometry_msgs/msg/TwistWithCovarianceStamped"](header=_header(ts, t, FRAMES["dvl"]),
                                                                      twist=tw), 0))
        rng = float(a) if np.isfinite(a) and a > 0 else math.inf
        out.append((TOPICS["altitude"], "sensor_msgs/msg/Range", _ns(t), T["sensor_msgs/msg/Range"](
            header=_header(ts, t, FRAMES["dvl"]), radiation_type=0, field_of_view=0.5, min_range=0.1,
            max_range=200.0, range=rng), 1))
    for t, z in zip(nav.depth.stamp_s, nav.depth.depth_m):
        p = SURFACE_PA + DENSITY_KGM3 * GRAVITY_MPS2 * float(z)
        out.append((TOPICS["depth"], "sensor_msgs/msg/FluidPressure", _ns(t), T["sensor_msgs/msg/FluidPressure"](
            header=_header(ts, t, FRAMES["depth"]), fluid_pressure=p, variance=0.0), 2))
    a = nav.attitude
    Rw = rpy_to_matrix_batch(a.roll_rad, a.pitch_rad, a.heading_rad)
    zero9 = np.zeros(9)
    unknown = np.r_[-1.0, np.zeros(8)]
    for t, R in zip(a.stamp_s, Rw):
        out.append((TOPICS["attitude"], "sensor_msgs/msg/Imu", _ns(t), T["sensor_msgs/msg/Imu"](
            header=_header(ts, t, FRAMES["attitude"]), orientation=_quat(ts, NED_R_ENU @ R @ F),
            orientation_covariance=zero9, angular_velocity=_vec(ts, (0, 0, 0)), angular_velocity_covariance=unknown,
            linear_acceleration=_vec(ts, (0, 0, 0)), linear_acceleration_covariance=unknown), 3))

    def navsat(t, lat, lon, alt, frame_id):
        return T["sensor_msgs/msg/NavSatFix"](
            header=_header(ts, t, frame_id), status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=float(lat), longitude=float(lon), altitude=float(alt), position_covariance=np.zeros(9),
            position_covariance_type=0)

    if nav.usbl is not None:
        u = nav.usbl
        lat, lon = frame.to_lat_lon(u.position_ned_m[:, 0], u.position_ned_m[:, 1])
        for i, t in enumerate(u.stamp_s):
            out.append((TOPICS["usbl"], "sensor_msgs/msg/NavSatFix", _ns(t),
                        navsat(t, lat[i], lon[i], -u.position_ned_m[i, 2], FRAMES["usbl"]), 4))
    if nav.gps is not None and len(nav.gps.stamp_s):
        g = nav.gps
        lat, lon = frame.to_lat_lon(g.position_ne_m[:, 0], g.position_ne_m[:, 1])
        for i, t in enumerate(g.stamp_s):
            out.append((TOPICS["gps"], "sensor_msgs/msg/NavSatFix", _ns(t), navsat(t, lat[i], lon[i], 0.0, "gps"), 5))
    t0 = min(x[2] for x in out) * 1e-9
    out.append(("/origin", "sensor_msgs/msg/NavSatFix", _ns(t0),
                navsat(t0, spec.origin.latitude_deg, spec.origin.longitude_deg, 0.0, "map"), 6))
    # static TF: the dive's lever arms (the right camera from the calibration's extrinsics)
    lv = spec.lever_arms
    tfs = []
    for key, arm, optical in (("dvl", lv.body_T_dvl, False), ("depth", lv.body_T_depth, False),
                              ("attitude", lv.body_T_attitude, False), ("usbl", lv.body_T_usbl, False),
                              ("cam_left", lv.body_T_cam_left, True)):
        tfs.append(("base_link", FRAMES[key], tf_from_lever_arm(arm, optical)))
    left_T_right = np.linalg.inv(calib.right_T_left)
    tfs.append((FRAMES["cam_left"], FRAMES["cam_right"], left_T_right))
    tf_msgs = [T["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t0, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=_vec(ts, M[:3, 3]), rotation=_quat(ts, M[:3, :3])))
        for parent, child, M in tfs]
    out.append(("/tf_static", "tf2_msgs/msg/TFMessage", _ns(t0), T["tf2_msgs/msg/TFMessage"](transforms=tf_msgs), 7))
    # images: the files as stored (no rescaling), with a CameraInfo each
    if nav.images is not None and len(nav.images):
        ci_l, ci_r = camera_info_messages(calib)
        bayer = None if str(spec.images.bayer).lower() == "none" else str(spec.images.bayer)
        im = nav.images
        folder = dive_root / spec.images.folder
        n_missing = 0
        for i, tl in enumerate(im.stamp_s):
            if read_image is None and not ((folder / im.left[i]).is_file() and (folder / im.right[i]).is_file()):
                n_missing += 1
                continue
            try:
                tr = parse_acfr_image_name(im.right[i])[0] + spec.time_offsets_s.images
            except ValueError:
                tr = float(tl)
            for side, name, t, ci, b in (("left", im.left[i], float(tl), ci_l, bayer),
                                         ("right", im.right[i], tr, ci_r, None)):
                out.append((TOPICS[f"image_{side}"], "sensor_msgs/msg/Image", _ns(t), ("image", folder / name, b,
                                                                                      FRAMES[f"cam_{side}"]), 8))
                out.append((TOPICS[f"camera_info_{side}"], "sensor_msgs/msg/CameraInfo", _ns(t),
                            _camera_info(
                                ts, header=_header(ts, t, FRAMES[f"cam_{side}"]), height=ci["height"],
                                width=ci["width"], distortion_model="plumb_bob", d=ci["d"], k=ci["k"], r=ci["r"],
                                p=ci["p"], binning_x=0, binning_y=0,
                                roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                          do_rectify=False)), 9))
        if n_missing:
            logger.warning("dive_messages: %d of %d pairs left out: their images are not on disk", n_missing, len(im))
    out.sort(key=lambda r: (r[2], r[4]))
    for topic, mt, ns, msg, _ in out:
        if isinstance(msg, tuple):  # images are read only when written, one at a time
            import cv2

            _, path, b, frame_id = msg
            img = read_image(path) if read_image is not None else cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise DiveLayoutError(f"{path}: cannot read the image to write into the bag")
            enc = image_encoding_for(img, b)
            data = np.ascontiguousarray(img).view(np.uint8).ravel()
            msg = T["sensor_msgs/msg/Image"](header=_header(ts, ns * 1e-9, frame_id), height=img.shape[0],
                                             width=img.shape[1], encoding=enc, is_bigendian=0,
                                             step=int(img.shape[1] * img.itemsize * (img.shape[2] if img.ndim == 3
                                                                                     else 1)), data=data)
        yield topic, mt, ns, msg


def _rename_truth_images(path: Path, source: Path, spec) -> None:
    """truth/image_classes.csv names the source's left images; in the bag a left image is named by its topic and
    log time (core.formats.rosbag), so evaluate's per-image habitat truth is rewritten to those names."""
    import csv
    import io

    from core.atomic import atomic_write_text
    from core.formats.load import load_nav

    if not path.is_file():
        return
    im = load_nav(source, spec).images
    if im is None:
        return
    topic = TOPICS["image_left"].lstrip("/")
    bag_name = {Path(l).name: f"{topic}/{_ns(float(t))}.img" for l, t in zip(im.left, im.stamp_s)}
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "image" not in rows[0]:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({**r, "image": bag_name.get(Path(r["image"]).name, r["image"])})
    atomic_write_text(path, buf.getvalue())


def write_rosbag_dive(source: str | os.PathLike, out: str | os.PathLike, storage: str = "mcap",
                      name: str = "dive", read_image=None) -> Path:
    """Write the dive at `source` as a bag dive folder `out` (module doc); storage mcap or sqlite3 (ROS 2), or
    rosbag1. Returns the bag's path. The truth/ folder is copied when the source has one. `read_image`: see
    dive_messages (the benchmarks give synthetic pixels)."""
    from core.dive_spec import load_dive_spec, locate_dive_spec
    from core.formats.rosbag import ros1_typestore, typestore

    source, out = Path(source), Path(out)
    spec = load_dive_spec(locate_dive_spec(source))
    if out.exists() and any(out.iterdir()):
        raise DiveLayoutError(f"{out}: exists and is not empty; give a new folder")
    out.mkdir(parents=True, exist_ok=True)
    # ROS 1 bags carry ROS 1's own message definitions (CameraInfo's D K R P, Header's seq), as a ROS 1 vehicle's do
    ts = ros1_typestore() if storage == "rosbag1" else typestore()
    if storage == "rosbag1":
        from rosbags.rosbag1 import Writer as Writer1

        bag = out / f"{name}.bag"
        writer = Writer1(bag)
        serialize = lambda m, t: ts.serialize_ros1(m, t)  # noqa: E731
    elif storage in ("mcap", "sqlite3"):
        from rosbags.rosbag2 import StoragePlugin, Writer

        bag = out / name
        writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                        else StoragePlugin.SQLITE3)
        serialize = lambda m, t: ts.serialize_cdr(m, t)  # noqa: E731
    else:
        raise ValueError(f"storage {storage!r} is not one of mcap, sqlite3, rosbag1")
    conns: dict[str, object] = {}
    n = 0
    with writer:
        for topic, mt, ns, msg in dive_messages(source, spec, ts, read_image):
            c = conns.get(topic)
            if c is None:
                c = conns[topic] = writer.add_connection(topic, mt, typestore=ts)
            writer.write(c, ns, serialize(msg, mt))
            n += 1
    if (source / "truth").is_dir():
        shutil.copytree(source / "truth", out / "truth")
        _rename_truth_images(out / "truth" / "image_classes.csv", source, spec)
    logger.info("write_rosbag_dive: %d messages on %d topics -> %s", n, len(conns), bag)
    return bag
