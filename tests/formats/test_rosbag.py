"""ROS 1 / ROS 2 bag dives (core.formats.rosbag): bags the tests write with rosbags' own writers, every message type
the reader takes, against values worked out here from the ROS conventions (REP-103/105); bad messages counted."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import SeafloorError, SensorDataError
from tests.formats.conftest import T0, make_calib, write_acfr_dive

LAT, LON = -33.84, 151.26
RHO_G = 1025.0 * 9.80665


def _ts():
    from core.formats.rosbag import typestore

    return typestore()


def _time(ts, t):
    sec = int(math.floor(t))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _hdr(ts, t, frame="base_link"):
    H = ts.types["std_msgs/msg/Header"]
    return H(stamp=_time(ts, t), frame_id=frame, **({"seq": 7} if "seq" in H.__dataclass_fields__ else {}))


def _v3(ts, x, y, z):
    return ts.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _q(ts, R):
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return ts.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


class Bag:
    """A bag being written (storage mcap, sqlite3 or rosbag1) with serialisation per storage."""

    def __init__(self, path: Path, storage: str):
        self.ts = _ts()
        if storage == "rosbag1":  # with ROS 1's own definitions (CameraInfo D K R P, Header seq)
            from rosbags.rosbag1 import Writer

            from core.formats.rosbag import ros1_typestore

            self.ts = ros1_typestore()

            self.w, self.ser = Writer(path), self.ts.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self.w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                            else StoragePlugin.SQLITE3)
            self.ser = self.ts.serialize_cdr
        self.conns = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *a):
        self.w.close()

    def put(self, topic, mt, t, msg=None, raw: bytes | None = None):
        c = self.conns.get(topic) or self.conns.setdefault(topic, self.w.add_connection(topic, mt, typestore=self.ts))
        self.w.write(c, int(round(t * 1e9)), raw if raw is not None else self.ser(msg, mt))


def enu_quat_of(roll, pitch, heading):
    """An Imu orientation (ENU <- FLU) for a NED roll/pitch/heading (rad): yaw_enu = 90 deg - heading, pitch
    flips sign, roll stays (the textbook conversion, written out independently of the reader)."""
    return Rotation.from_euler("ZYX", [math.pi / 2 - heading, -pitch, roll]).as_matrix()


def write_bag(path: Path, storage: str = "mcap", *, n: int = 30, bad: bool = False, usbl_pose: bool = False,
              compressed: bool = False) -> dict:
    """A bag with every message type the reader takes (and /tf_static); returns the truth used to write it."""
    rng = np.random.default_rng(1)
    truth = {"t": T0 + 0.2 * np.arange(n), "v_flu": rng.normal(0, 0.3, (n, 3)), "alt": 2 + 0.1 * rng.random(n),
             "depth": 20 + 0.5 * rng.random(n), "rpy": np.column_stack([0.05 * rng.standard_normal(n),
                                                                          0.03 * rng.standard_normal(n),
                                                                          np.linspace(0.1, 6.2, n)])}
    calib = make_calib((64, 48))
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(calib.K_left, calib.dist_left, calib.K_right, calib.dist_right,
                                                (64, 48), calib.right_R_left, calib.right_t_left_m.reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    truth["calib"] = calib
    imgs = []
    with Bag(path, storage) as b:
        ts = b.ts
        T = ts.types
        tf = [("dvl_link", [0.3, 0.1, -0.4], Rotation.from_euler("z", 45, degrees=True).as_matrix()),
              ("imu_link", [0.0, 0.0, 0.0], np.eye(3)),
              ("cam_opt", [0.6, 0.035, -0.45], np.array([[0.0, -1, 0], [-1, 0, 0], [0, 0, -1]]))]
        b.put("/tf_static", "tf2_msgs/msg/TFMessage", T0 - 1, T["tf2_msgs/msg/TFMessage"](transforms=[
            T["geometry_msgs/msg/TransformStamped"](header=_hdr(ts, T0 - 1, "base_link"), child_frame_id=c,
                                                    transform=T["geometry_msgs/msg/Transform"](
                                                        translation=_v3(ts, *x), rotation=_q(ts, R)))
            for c, x, R in tf]))
        b.put("/origin", "sensor_msgs/msg/NavSatFix", T0 - 1, T["sensor_msgs/msg/NavSatFix"](
            header=_hdr(ts, T0 - 1, "map"), status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=LAT, longitude=LON, altitude=0.0, position_covariance=np.zeros(9), position_covariance_type=0))
        for i, t in enumerate(truth["t"]):
            v = truth["v_flu"][i]
            tw = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                linear=_v3(ts, *v), angular=_v3(ts, 0, 0, 0)), covariance=np.zeros(36))
            b.put("/dvl/twist", "geometry_msgs/msg/TwistWithCovarianceStamped", t,
                  T["geometry_msgs/msg/TwistWithCovarianceStamped"](header=_hdr(ts, t, "dvl_link"), twist=tw))
            b.put("/dvl/range", "sensor_msgs/msg/Range", t, T["sensor_msgs/msg/Range"](
                header=_hdr(ts, t, "dvl_link"), radiation_type=0, field_of_view=0.1, min_range=0.1, max_range=100.0,
                range=float(truth["alt"][i])))
            b.put("/pressure", "sensor_msgs/msg/FluidPressure", t, T["sensor_msgs/msg/FluidPressure"](
                header=_hdr(ts, t, "depth_link"), fluid_pressure=101325.0 + RHO_G * truth["depth"][i], variance=0.0))
            R = enu_quat_of(*truth["rpy"][i])
            b.put("/imu/data", "sensor_msgs/msg/Imu", t, T["sensor_msgs/msg/Imu"](
                header=_hdr(ts, t, "imu_link"), orientation=_q(ts, R), orientation_covariance=np.zeros(9),
                angular_velocity=_v3(ts, 0, 0, 0), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=_v3(ts, 0, 0, 0), linear_acceleration_covariance=np.zeros(9)))
            if i % 5 == 0:
                n_, e_ = 0.5 * i, -0.2 * i
                if usbl_pose:
                    pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=e_, y=n_, z=-truth["depth"][i]),
                        orientation=_q(ts, np.eye(3))), covariance=np.zeros(36))
                    b.put("/usbl/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", t,
                          T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=_hdr(ts, t, "map"), pose=pose))
                else:
                    from core.geo import LocalFrame

                    la, lo = LocalFrame(LAT, LON).to_lat_lon(np.array([n_]), np.array([e_]))
                    b.put("/usbl/fix", "sensor_msgs/msg/NavSatFix", t, T["sensor_msgs/msg/NavSatFix"](
                        header=_hdr(ts, t, "usbl_link"), status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                        latitude=float(la[0]), longitude=float(lo[0]), altitude=-float(truth["depth"][i]),
                        position_covariance=np.zeros(9), position_covariance_type=0))
            if i % 3 == 0:  # images at ~1.7 Hz; the right one 3 ms after the left (one 40 ms: unpaired)
                img_l = rng.integers(0, 4096, (48, 64)).astype(np.uint16)
                img_r = rng.integers(0, 255, (48, 64, 3)).astype(np.uint8)
                dt = 0.040 if i == 9 else 0.003
                for side, img, tt, enc in (("left", img_l, t + 0.01, "bayer_rggb16"),
                                           ("right", img_r, t + 0.01 + dt, "rgb8")):
                    if compressed:
                        ok, buf = cv2.imencode(".png", img)
                        b.put(f"/stereo/{side}/image_raw/compressed", "sensor_msgs/msg/CompressedImage", tt,
                              T["sensor_msgs/msg/CompressedImage"](header=_hdr(ts, tt, "cam_opt"), format="png",
                                                                   data=buf.ravel()))
                    else:
                        data = np.ascontiguousarray(img).view(np.uint8).ravel()
                        b.put(f"/stereo/{side}/image_raw", "sensor_msgs/msg/Image", tt, T["sensor_msgs/msg/Image"](
                            header=_hdr(ts, tt, "cam_opt"), height=48, width=64, encoding=enc, is_bigendian=0,
                            step=64 * img.itemsize * (img.shape[2] if img.ndim == 3 else 1), data=data))
                    imgs.append((side, tt, img))
                    K, R_, P = ((calib.K_left, R1, P1) if side == "left" else (calib.K_right, R2, P2))
                    D = calib.dist_left if side == "left" else calib.dist_right
                    m = "dkrp" if "d" in T["sensor_msgs/msg/CameraInfo"].__dataclass_fields__ else "DKRP"
                    b.put(f"/stereo/{side}/camera_info", "sensor_msgs/msg/CameraInfo", tt,
                          T["sensor_msgs/msg/CameraInfo"](
                              header=_hdr(ts, tt, "cam_opt"), height=48, width=64, distortion_model="plumb_bob",
                              **{m[0]: np.asarray(D, float), m[1]: np.asarray(K, float).ravel(), m[2]: R_.ravel(),
                                 m[3]: P.ravel()},
                              binning_x=0, binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](
                                  x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)))
        if bad:
            t = truth["t"][-1] + 0.1
            b.put("/imu/data", "sensor_msgs/msg/Imu", t, raw=b"\x00\x01\x02")  # cannot be decoded
            b.put("/usbl/fix", "sensor_msgs/msg/NavSatFix", t, T["sensor_msgs/msg/NavSatFix"](
                header=_hdr(ts, t, "usbl_link"), status=T["sensor_msgs/msg/NavSatStatus"](status=-1, service=1),
                latitude=0.0, longitude=0.0, altitude=0.0, position_covariance=np.zeros(9),
                position_covariance_type=0))
            b.put("/pressure", "sensor_msgs/msg/FluidPressure", t + 0.05, T["sensor_msgs/msg/FluidPressure"](
                header=_hdr(ts, t, "depth_link"), fluid_pressure=float("nan"), variance=0.0))
    truth["images"] = imgs
    return truth


def _spec(tmp_path: Path, bag: str, usbl="/usbl/fix", image="/stereo/{}/image_raw"):
    from core.dive_spec import load_dive_spec

    (tmp_path / "dive.yaml").write_text(f"""origin: {{latitude_deg: {LAT}, longitude_deg: {LON}}}
nav: {{format: rosbag, files: [{bag}]}}
images: {{format: rosbag, folder: {bag}, bayer: RGGB}}
calibration: {{format: camera_info, file: {bag}}}
ros: {{dvl: /dvl/twist, altitude: /dvl/range, depth: /pressure, attitude: /imu/data, usbl: {usbl},
      image_left: {image.format('left')}, image_right: {image.format('right')},
      camera_info_left: /stereo/left/camera_info, camera_info_right: /stereo/right/camera_info}}
""")
    return load_dive_spec(tmp_path / "dive.yaml")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "rosbag1"])
def test_every_message_type_reads_back_in_seafloors_axes(tmp_path, storage):
    from core.formats.load import load_calibration, load_nav

    name = "dive.bag" if storage == "rosbag1" else "dive"
    truth = write_bag(tmp_path / name, storage)
    spec = _spec(tmp_path, name)
    nav = load_nav(tmp_path, spec)
    t = truth["t"]
    assert np.allclose(nav.dvl.stamp_s, t, atol=1e-6)
    # FLU -> FRD: y and z change sign
    assert np.allclose(nav.dvl.velocity_body_mps, truth["v_flu"] * [1, -1, -1], atol=1e-9)
    assert np.allclose(nav.dvl.altitude_m, truth["alt"], atol=1e-5)  # Range is float32
    assert np.allclose(nav.depth.depth_m, truth["depth"], atol=1e-9)
    r, p, h = truth["rpy"].T
    assert np.allclose(nav.attitude.roll_rad, r, atol=1e-9) and np.allclose(nav.attitude.pitch_rad, p, atol=1e-9)
    assert np.allclose(np.angle(np.exp(1j * (nav.attitude.heading_rad - h))), 0, atol=1e-9)
    k = np.arange(0, len(t), 5)
    assert np.allclose(nav.usbl.position_ned_m, np.column_stack([0.5 * k, -0.2 * k, truth["depth"][k]]), atol=1e-4)
    # 10 left and 10 right images: the one right image 40 ms late is not a pair (as for ACFR pairs)
    assert len(nav.images) == 9
    assert nav.report.counts.get("unpaired image") == 2
    assert np.allclose(nav.images.stamp_s, [tt for s, tt, _ in truth["images"] if s == "left" and
                                            abs(tt - (t[9] + 0.01)) > 1e-6], atol=1e-6)
    # images stream from the bag, as the files would read
    from core.image_source import image_exists, in_bag
    from stereo.preprocess import load_raw_grey

    lefts = [img for s, tt, img in truth["images"] if s == "left"]
    rights = [img for s, tt, img in truth["images"] if s == "right"]
    path_l = tmp_path / spec.images.folder / nav.images.left[0]
    assert in_bag(path_l) and image_exists(path_l) and not path_l.exists()
    from core.image_source import read_bag_image

    assert np.array_equal(read_bag_image(path_l), lefts[0])
    assert np.array_equal(read_bag_image(tmp_path / spec.images.folder / nav.images.right[0]),
                          cv2.cvtColor(rights[0], cv2.COLOR_RGB2BGR))  # rgb8 comes back as a file would: BGR
    assert load_raw_grey(path_l, "rggb").shape == (48, 64)
    # calibration from camera_info: K, D, and the extrinsics from R and P
    c, ref = load_calibration(tmp_path, spec), truth["calib"]
    assert np.allclose(c.K_left, ref.K_left) and np.allclose(c.dist_right, ref.dist_right)
    assert np.allclose(c.right_R_left, ref.right_R_left, atol=1e-9)
    assert np.allclose(c.right_t_left_m, ref.right_t_left_m, atol=1e-9)
    assert c.image_size == (64, 48)


def test_compressed_images_and_a_usbl_pose_topic(tmp_path):
    from core.formats.load import load_nav
    from core.image_source import read_bag_image

    truth = write_bag(tmp_path / "dive", "mcap", compressed=True, usbl_pose=True)
    spec = _spec(tmp_path, "dive", usbl="/usbl/pose", image="/stereo/{}/image_raw/compressed")
    nav = load_nav(tmp_path, spec)
    k = np.arange(0, len(truth["t"]), 5)
    # local ENU pose -> NED: north = y, east = x, depth = -z
    assert np.allclose(nav.usbl.position_ned_m, np.column_stack([0.5 * k, -0.2 * k, truth["depth"][k]]), atol=1e-9)
    lefts = [img for s, tt, img in truth["images"] if s == "left"]
    assert np.array_equal(read_bag_image(tmp_path / "dive" / nav.images.left[1]), lefts[1])


def test_lever_arms_from_static_tf(tmp_path):
    from core.formats.rosbag import lever_arms_from_bag

    write_bag(tmp_path / "dive", "mcap")
    arms, notes = lever_arms_from_bag([tmp_path / "dive"], {"dvl": "/dvl/twist", "attitude": "/imu/data",
                                                            "image_left": "/stereo/left/image_raw"})
    # base_link FLU (0.3, 0.1, -0.4), yawed 45 deg left -> body FRD (0.3, -0.1, 0.4), yawed 45 deg to port (-45)
    assert np.allclose(arms["body_T_dvl"], [0.3, -0.1, 0.4, 0, 0, -45], atol=1e-6)
    assert np.allclose(arms["body_T_attitude"], [0, 0, 0, 0, 0, 0], atol=1e-9)
    # the optical frame: image right to starboard, image down to aft, optical axis down = seafloor's yaw 90
    assert np.allclose(arms["body_T_cam_left"], [0.6, -0.035, 0.45, 0, 0, 90], atol=1e-6)


def test_bad_messages_are_counted_with_topic_and_index_and_never_fatal_alone(tmp_path):
    from core.formats.load import load_nav

    write_bag(tmp_path / "dive", "mcap", bad=True)
    nav = load_nav(tmp_path, _spec(tmp_path, "dive"))
    rep = nav.report
    assert rep.counts["malformed Imu message (/imu/data)"] == 1
    assert rep.examples["malformed Imu message (/imu/data)"][0] == "dive:/imu/data#30"
    assert rep.counts["malformed FluidPressure message (/pressure)"] == 1
    assert rep.counts["NavSatFix without a fix (skipped)"] == 1
    assert rep.examples["NavSatFix without a fix (skipped)"] == ["dive:/usbl/fix#6"]
    assert len(nav.attitude.stamp_s) == 30 and len(nav.depth.stamp_s) == 30 and len(nav.usbl.stamp_s) == 6


def test_a_topic_of_mostly_bad_messages_is_unreadable(tmp_path):
    from core.formats.load import load_nav

    ts = _ts()
    with Bag(tmp_path / "dive", "mcap") as b:
        for i in range(10):
            b.put("/dvl/twist", "geometry_msgs/msg/TwistWithCovarianceStamped", T0 + i, raw=b"\x00" * 7)
        for i in range(10):
            b.put("/pressure", "sensor_msgs/msg/FluidPressure", T0 + i, ts.types["sensor_msgs/msg/FluidPressure"](
                header=_hdr(ts, T0 + i), fluid_pressure=2e5, variance=0.0))
    with pytest.raises(SensorDataError, match=r"/dvl/twist: unreadable: 10 of 10 messages are malformed"):
        load_nav(tmp_path, _spec(tmp_path, "dive"))


def test_a_mapped_topic_of_the_wrong_type_or_absent_is_a_clear_error(tmp_path):
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav

    write_bag(tmp_path / "dive", "mcap")
    spec = _spec(tmp_path, "dive")
    text = (tmp_path / "dive.yaml").read_text()
    (tmp_path / "dive.yaml").write_text(text.replace("depth: /pressure", "depth: /imu/data"))
    with pytest.raises(SensorDataError, match=r"ros.depth: topic /imu/data holds sensor_msgs/msg/Imu, expected "
                                              r"sensor_msgs/msg/FluidPressure"):
        load_nav(tmp_path, load_dive_spec(tmp_path / "dive.yaml"))
    (tmp_path / "dive.yaml").write_text(text.replace("depth: /pressure", "depth: /nope"))
    with pytest.raises(SensorDataError, match=r"ros.depth: topic '/nope' is not in the bag \(topics: /dvl/range"):
        load_nav(tmp_path, load_dive_spec(tmp_path / "dive.yaml"))
    assert spec.ros.dvl == "/dvl/twist"


def test_an_image_name_pointing_at_no_message_is_a_sensor_data_error(tmp_path):
    from core.image_source import read_bag_image

    write_bag(tmp_path / "dive", "mcap", n=4)
    with pytest.raises(SensorDataError, match=r"/stereo/left/image_raw: no image message at log time 123 ns"):
        read_bag_image(tmp_path / "dive" / "stereo/left/image_raw/123.img")
    with pytest.raises(SensorDataError, match=r"no such image topic"):
        read_bag_image(tmp_path / "dive" / "no/topic/123.img")


def test_init_on_a_folder_of_bags_and_check_shows_every_topic(tmp_path):
    """Two ROS 1 bags in a folder (split bags: one with everything, one with the GPS): init names both and maps the
    topics; the reader merges them; check prints each topic's count, rate and gaps and what it is used as. A mix of
    ROS 1 and ROS 2 bags is refused with a clear error (rosbags reads one kind at a time)."""
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav
    from pipeline.inspect_dive import check_dive, format_check, init_dive

    dive = tmp_path / "dive"
    dive.mkdir()
    write_bag(dive / "all.bag", "rosbag1")
    with Bag(dive / "gps.bag", "rosbag1") as b:
        ts = b.ts
        for i in range(3):
            b.put("/gps/fix", "sensor_msgs/msg/NavSatFix", T0 + i, ts.types["sensor_msgs/msg/NavSatFix"](
                header=_hdr(ts, T0 + i, "gps"), status=ts.types["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                latitude=LAT, longitude=LON + 1e-5 * i, altitude=0.0, position_covariance=np.zeros(9),
                position_covariance_type=0))
    out, det = init_dive(dive)
    text = out.read_text()
    for needle in ('files: ["all.bag", "gps.bag"]', "format: rosbag", 'dvl: "/dvl/twist"', 'depth: "/pressure"',
                   'attitude: "/imu/data"', 'usbl: "/usbl/fix"', 'gps: "/gps/fix"',
                   'image_left: "/stereo/left/image_raw"',
                   "format: camera_info", "origin: {latitude_deg: -33.84, longitude_deg: 151.26}",
                   "body_T_dvl: [0.3, -0.1, 0.4", "REVIEW"):
        assert needle in text, needle
    nav = load_nav(dive, load_dive_spec(out))
    assert len(nav.gps.stamp_s) == 3 and np.allclose(nav.gps.position_ne_m[:, 0], 0.0, atol=1e-6)
    assert np.all(np.diff(nav.gps.position_ne_m[:, 1]) > 0.9)  # 1e-5 deg of longitude: about 0.93 m east
    res = check_dive(dive, n_image_pairs=0)
    shown = format_check(res)
    assert [s.name for s in res.sources][:3] == ["/dvl/range", "/dvl/twist", "/gps/fix"]
    row = next(s for s in res.sources if s.name == "/dvl/twist")
    assert row.count == 30 and abs(row.rate_hz - 5.0) < 1e-6 and row.n_gaps == 0
    for needle in ("TwistWithCovarianceStamped; dvl", "NavSatFix; gps", "TFMessage; lever arms (init)",
                   "NavSatFix; origin (init)"):
        assert needle in shown, needle
    assert res.n_pairs == 9 and res.n_unpaired == 2
    write_bag(dive / "ros2", "mcap", n=3)
    from core.formats.rosbag import open_bags

    with pytest.raises(SeafloorError, match=r"a mix of ROS 1 \(.bag\) and ROS 2 bags"):
        open_bags([dive / "all.bag", dive / "ros2"])


def test_a_simulated_dive_written_as_a_bag_reads_as_the_source(tmp_path):
    """simulation.writers_ros round trip on a small ACFR dive: every reading and every image comes back."""
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_calibration, load_nav
    from pipeline.inspect_dive import init_dive
    from simulation.writers_ros import write_rosbag_dive

    src = write_acfr_dive(tmp_path / "acfr")
    init_dive(src)
    (src / "truth").mkdir()
    left0 = load_nav(src, load_dive_spec(src / "dive.yaml")).images.left[0]
    (src / "truth" / "image_classes.csv").write_text(f"image,class,class_index,share\n{left0},reef,2,0.9\n")
    write_rosbag_dive(src, tmp_path / "bag", "sqlite3")
    init_dive(tmp_path / "bag")
    a, sa = load_nav(src, load_dive_spec(src / "dive.yaml")), load_dive_spec(src / "dive.yaml")
    sb = load_dive_spec(tmp_path / "bag" / "dive.yaml")
    b = load_nav(tmp_path / "bag", sb)
    assert np.array_equal(a.dvl.stamp_s, b.dvl.stamp_s) and np.array_equal(a.dvl.valid, b.dvl.valid)
    ok = a.dvl.valid
    assert np.allclose(a.dvl.velocity_body_mps[ok], b.dvl.velocity_body_mps[ok], atol=1e-12)
    assert np.allclose(a.depth.depth_m, b.depth.depth_m, atol=1e-9)
    assert np.allclose(a.attitude.roll_rad, b.attitude.roll_rad, atol=1e-12)
    assert np.allclose(a.usbl.position_ned_m, b.usbl.position_ned_m, atol=1e-6)
    assert np.array_equal(a.images.stamp_s, b.images.stamp_s)
    ca, cb = load_calibration(src, sa), load_calibration(tmp_path / "bag", sb)
    assert np.allclose(ca.right_t_left_m, cb.right_t_left_m, atol=1e-9)
    for arm, v in vars(sa.lever_arms).items():  # through /tf_static and back
        assert np.allclose(getattr(sb.lever_arms, arm), v, atol=1e-6), arm
    # evaluate's per-image habitat truth follows the images to their names in the bag
    assert (tmp_path / "bag" / "truth" / "image_classes.csv").read_text().splitlines()[1] == \
        f"{b.images.left[0]},reef,2,0.9"
    from core.image_source import read_bag_image

    img = cv2.imread(str(src / sa.images.folder / a.images.right[2]), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(read_bag_image(tmp_path / "bag" / sb.images.folder / b.images.right[2]), img)


def test_not_a_bag_is_a_dive_layout_error(tmp_path):
    from core.formats.rosbag import open_bags

    (tmp_path / "x.bag").write_bytes(b"not a bag at all")
    with pytest.raises(SeafloorError, match=r"x.bag: not a readable ROS bag"):
        open_bags([tmp_path / "x.bag"])
