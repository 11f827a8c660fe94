"""The schema of `dive.yaml`: which formats and files a dive has, its origin, clock offsets and lever arms.

Example (written by `seafloor init` for a real ACFR dive, and by `seafloor simulate`):

    version: 1
    name: r20240512_031500_demo
    vehicle: sirius
    origin: {latitude_deg: -33.8400, longitude_deg: 151.2600}
    nav: {format: acfr_raw, files: [dRAWLOGS_cv/combined.RAW.auv]}
    images: {format: acfr, folder: i20240512_031500_cv, bayer: RGGB}
    calibration: {format: acfr_calib, file: calib/stereo.calib}
    time_offsets_s: {dvl: 0.0, depth: 0.0, attitude: 0.0, usbl: 0.0, images: 0.0}
    lever_arms:            # body_T_sensor: [x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg] in body axes
      body_T_dvl: [0.0, 0.0, 0.3, 0, 0, 0]
      body_T_cam_left: [0.5, -0.035, 0.4, 0, 0, 90]
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from core.dataclass_yaml import from_dict, to_dict
from core.errors import ConfigError, DiveLayoutError


@dataclass(frozen=True)
class Origin:
    latitude_deg: float
    """WGS84 latitude of the local NED frame's origin."""
    longitude_deg: float
    """WGS84 longitude of the origin."""


@dataclass(frozen=True)
class NavSource:
    format: Literal["acfr_raw", "native", "oplab", "rosbag"] = "acfr_raw"
    """acfr_raw: ACFR `*.RAW.auv` logs; native: seafloor's CSV folder (docs/native-format.md); oplab: an oplab
    mission.yaml and its parsed nav_standard.json; rosbag: ROS 1 or ROS 2 bags (topics in `ros`)."""
    files: tuple[str, ...] = ()
    """Log files (acfr_raw), the folder of CSVs (native), mission.yaml then nav_standard.json (oplab), or the bags
    (rosbag: .bag files, ROS 2 bag folders, or .mcap/.db3 files), relative to the dive folder."""
    attitude_source: str = "auto"
    """Which attitude stream to use: PHINS_COMPASS, 3DM, RDI, or auto (the best one present)."""


@dataclass(frozen=True)
class ImageSource:
    format: Literal["acfr", "native", "oplab", "rosbag"] = "acfr"
    """acfr: `PR_YYYYMMDD_HHMMSS_mmm_LC16.tif`/`RC16` names; native: an images.csv listing the pairs; oplab: the
    image records of nav_standard.json, else the cameras' acfr_standard names; rosbag: image topics of the bag."""
    folder: str = "images"
    """Image folder, relative to the dive folder (rosbag: the bag the image topics are in)."""
    bayer: Literal["RGGB", "BGGR", "GRBG", "GBRG", "none"] = "RGGB"
    """Bayer pattern of the left (colour) camera; none for already demosaiced images."""
    max_pair_dt_s: float = 0.01
    """A left and a right image further apart in time than this are not a pair."""
    black_level: float = 0.0
    """Digital number of black (the sensor's offset), in the files' own scale."""
    white_level: float | None = None
    """Digital number of full scale in the files' own scale: 4095 for a 12-bit camera writing 16-bit TIFFs, 65535
    for 16-bit data, 255 for 8-bit. None: the container's maximum (255, 65535, or 1.0 for floats). `seafloor init`
    measures it from a sample of the dive's images."""


@dataclass(frozen=True)
class CalibrationSource:
    format: Literal["acfr_calib", "opencv_yaml", "camera_info"] = "acfr_calib"
    """acfr_calib: ACFR `.calib` (55/57/100 numbers); opencv_yaml: OpenCV FileStorage stereo YAML (oplab's
    calibration files too); camera_info: the left and right sensor_msgs/CameraInfo topics of a bag (`ros`)."""
    file: str = "calib/stereo.calib"
    """Calibration file, relative to the dive folder (camera_info: the bag that holds the topics)."""


@dataclass(frozen=True)
class TimeOffsets:
    dvl: float = 0.0
    """Seconds added to DVL stamps to bring them to UTC."""
    depth: float = 0.0
    """Seconds added to depth stamps."""
    attitude: float = 0.0
    """Seconds added to attitude stamps."""
    usbl: float = 0.0
    """Seconds added to USBL stamps."""
    images: float = 0.0
    """Seconds added to image stamps."""


LeverArm = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class LeverArms:
    """body_T_sensor per sensor as [x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg] (body axes: x fwd, y stbd, z down)."""

    body_T_dvl: LeverArm = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """DVL position and mounting; its velocities are rotated into body axes with it."""
    body_T_depth: LeverArm = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Pressure sensor position (its angles are ignored)."""
    body_T_attitude: LeverArm = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Attitude sensor mounting (its angles are removed from the readings)."""
    body_T_usbl: LeverArm = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """USBL transponder position."""
    body_T_cam_left: LeverArm = (0.0, 0.0, 0.0, 0.0, 0.0, 90.0)
    """Left camera: a down-looking camera with the image top to the bow has yaw 90 deg."""


@dataclass(frozen=True)
class NavLimits:
    """What the vehicle can do. `seafloor check` counts readings outside these as warnings with file:line examples
    (the navigation down-weights outliers on its own; these limits change nothing it computes)."""

    max_depth_m: float = 6000.0
    """Deepest the vehicle can go (its rated depth); a deeper reading is impossible."""
    min_depth_m: float = -1.0
    """Shallowest plausible depth: above the surface by more than waves and a pressure offset explain."""
    max_vertical_speed_mps: float = 2.0
    """Fastest plausible climb or dive; a depth step faster than this (plus 0.5 m of noise) is a jump."""
    usbl_max_dr_distance_m: float = 10.0
    """A USBL fix further than this (or than 5 robust sigmas of the fixes' scatter, whichever is more) from dead
    reckoning, once dead reckoning's slow drift is removed, is counted as an outlier."""


@dataclass(frozen=True)
class RosTopics:
    """Which topic of a ROS bag is which sensor (nav.format rosbag; `seafloor init` fills it in). An empty topic is
    a sensor the dive does not have. Axes follow REP-103/105: sensor frames x forward, y left, z up; orientation
    and local positions in ENU. The reader turns them into seafloor's (x forward, y starboard, z down; NED)."""

    dvl: str = ""
    """geometry_msgs/TwistWithCovarianceStamped (or TwistStamped): bottom-track velocity in the DVL's frame."""
    altitude: str = ""
    """sensor_msgs/Range: the DVL's altitude above the seafloor."""
    depth: str = ""
    """sensor_msgs/FluidPressure (Pa), turned into depth with water_density_kgm3 and surface_pressure_pa."""
    attitude: str = ""
    """sensor_msgs/Imu: the orientation quaternion (world ENU from the IMU's frame)."""
    usbl: str = ""
    """sensor_msgs/NavSatFix (altitude = minus depth) or geometry_msgs/PoseWithCovarianceStamped (local ENU)."""
    gps: str = ""
    """sensor_msgs/NavSatFix of the vehicle's GPS (at the surface)."""
    image_left: str = ""
    """sensor_msgs/Image or CompressedImage of the left camera."""
    image_right: str = ""
    """sensor_msgs/Image or CompressedImage of the right camera."""
    camera_info_left: str = ""
    """sensor_msgs/CameraInfo of the left camera."""
    camera_info_right: str = ""
    """sensor_msgs/CameraInfo of the right camera; its projection matrix gives the baseline."""
    base_frame: str = "base_link"
    """The vehicle's body frame in the bag's TF (the lever arms are from it)."""
    water_density_kgm3: float = 1025.0
    """Density of the water for pressure to depth."""
    surface_pressure_pa: float = 101325.0
    """Pressure at the surface (atmosphere), subtracted before pressure to depth."""


@dataclass(frozen=True)
class DiveSpec:
    origin: Origin
    """Origin of the dive's local NED frame."""
    version: int = 1
    """Schema version of dive.yaml."""
    name: str = "dive"
    """Human name of the dive."""
    vehicle: str = "unknown"
    """Vehicle name (e.g. sirius)."""
    nav: NavSource = field(default_factory=NavSource)
    """Navigation logs."""
    images: ImageSource = field(default_factory=ImageSource)
    """Stereo images."""
    calibration: CalibrationSource = field(default_factory=CalibrationSource)
    """Stereo calibration."""
    time_offsets_s: TimeOffsets = field(default_factory=TimeOffsets)
    """Clock offsets per sensor."""
    lever_arms: LeverArms = field(default_factory=LeverArms)
    """Sensor positions and mountings in the body frame."""
    limits: NavLimits = field(default_factory=NavLimits)
    """Plausibility limits for `seafloor check`."""
    ros: RosTopics = field(default_factory=RosTopics)
    """Topic mapping of a ROS bag dive (nav.format rosbag)."""
    truth: str | None = None
    """Folder of ground truth (simulated dives only), relative to the dive folder."""
    notes: str = ""
    """Free text."""


def locate_dive_spec(dive_root: str | os.PathLike, products: str | os.PathLike | None = None) -> Path:
    """The dive.yaml that describes `dive_root`: `products/dive.yaml` when there is one, else `dive_root/dive.yaml`.

    The products folder's copy wins: it is the one `seafloor init DIVE --out DIR` wrote for those products (a
    read-only dive cannot hold its own), and products made from it must keep using it even if the dive later
    gets a dive.yaml of its own. Paths inside it stay relative to the dive folder.
    """
    root = Path(dive_root)
    found = [p for p in ([Path(products) / "dive.yaml"] if products else []) + [root / "dive.yaml"] if p.is_file()]
    if not found:
        where = f"{root}" + (f" or {products}" if products else "")
        raise DiveLayoutError(f"{root / 'dive.yaml'}: no dive.yaml in {where} (run `seafloor init {root}` to write one, "
                              "or `seafloor init DIVE --out DIR` for a read-only dive and pass the same --out DIR "
                              "to check and process)")
    if len(found) == 2:
        import logging

        logging.getLogger(__name__).info("dive.yaml: using %s (the products folder's) rather than %s", found[0],
                                         found[1])
    return found[0]


def load_dive_spec(path: str | os.PathLike) -> DiveSpec:
    from core.formats.textio import load_yaml, read_text

    path = Path(path)
    if not path.exists():
        raise DiveLayoutError(f"{path}: no dive.yaml (run `seafloor init {path.parent}` to write one)")
    text = read_text(path, DiveLayoutError, "dive.yaml")
    data = load_yaml(text, path, DiveLayoutError) or {}
    if not isinstance(data, dict):
        raise DiveLayoutError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    if "origin" not in data:
        raise DiveLayoutError(f"{path}: missing key 'origin' (latitude_deg, longitude_deg)")
    try:
        return from_dict(DiveSpec, data)
    except ConfigError as e:
        line = _line_of_key(text, str(e).split(":")[0])
        raise DiveLayoutError(f"{path}{line}: {e}") from None


def _line_of_key(text: str, dotted: str) -> str:
    """':<line>' of the key a ConfigError names (`lever_arms.body_T_dvl[2]`): the last part, searched after the
    line of each part before it (so `images.folder` is not found under `nav`); '' when not found."""
    import re

    start = 0
    found = ""
    lines = text.splitlines()
    for key in re.sub(r"\[\d+\]", "", dotted).split("."):
        pat = re.compile(rf"(^|[\s{{,]){re.escape(key)}\s*:")
        hit = next((i for i in range(start, len(lines)) if pat.search(lines[i].split("#", 1)[0])), None)
        if hit is None:
            break
        start, found = hit, f":{hit + 1}"
    return found


def dump_dive_spec(spec: DiveSpec) -> dict:
    d = to_dict(spec)
    if spec.nav.format != "rosbag" and spec.ros == RosTopics():
        d.pop("ros", None)  # a section only bag dives have
    return d
