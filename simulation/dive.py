"""A simulated dive in memory: terrain, plan, true motion, sensor measurements and image times (no files)."""

from __future__ import annotations

import datetime as _dt
import logging
import time
from dataclasses import dataclass

import numpy as np

from core.frames import invert_pose, lever_arm_pose
from core.measurements import ImagePairs, NavMeasurements
from core.trajectory import Trajectory
from core.dive_spec import CalibrationSource, DiveSpec, ImageSource, NavSource, Origin
from simulation.camera import field_of_view_rad, sirius_calibration
from simulation.config import NoiseConfig, SimConfig
from simulation.sensors import SensorErrors, sample_sensors
from simulation.survey import SurveyPlan, footprint_at, plan_survey
from simulation.terrain import Terrain, make_terrain
from simulation.vehicle import VehicleMotion, fly
from core.camera import StereoCalibration

logger = logging.getLogger(__name__)

SENSORS = ("dvl", "depth", "attitude", "usbl", "cam_left")


@dataclass
class SimulatedNav:
    """Everything about a simulated dive except the rendered images. See docs/simulation.md for each field."""

    config: SimConfig
    seed: int
    truth_body: Trajectory  # world_T_body on the vehicle.rate_hz grid (10 Hz), world = local NED of the origin
    truth_cam: Trajectory  # world_T_cam_left at the stereo pair stamps (2 Hz); ids = pair index
    nav: NavMeasurements  # noisy DVL, depth, attitude, USBL, GPS (at the surface) and ImagePairs (ACFR names)
    body_T_sensors: dict[str, np.ndarray]  # dvl, depth, attitude, usbl, cam_left, cam_right -> (4, 4)
    noise: NoiseConfig
    spec: DiveSpec
    calibration: StereoCalibration  # at the image size written
    terrain: Terrain
    plan: SurveyPlan
    motion: VehicleMotion
    errors: SensorErrors
    dive_name: str  # r<YYYYMMDD_HHMMSS>_<name>
    raw_file: str  # dRAWLOGS_cv/<name>.RAW.auv, relative to the dive folder

    @property
    def images(self) -> ImagePairs:
        assert self.nav.images is not None
        return self.nav.images


def start_stamp(cfg: SimConfig) -> float:
    t = _dt.datetime.fromisoformat(cfg.start_time_utc)
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.timezone.utc)
    return t.timestamp()


def image_name(stamp_s: float, side: str) -> str:
    from core.formats.acfr_images import acfr_image_name

    return acfr_image_name(stamp_s, side)  # type: ignore[arg-type]


def simulate_nav(preset_or_config: str | SimConfig = "tiny", seed: int = 0, overrides: dict | None = None
                 ) -> SimulatedNav:
    """Simulate a dive's terrain, plan, truth and navigation measurements (deterministic for a seed)."""
    from simulation.presets import make_config

    t_wall = time.perf_counter()
    if isinstance(preset_or_config, str):
        cfg = make_config(preset_or_config, overrides)
    else:
        cfg = preset_or_config if not overrides else make_config(None, _merge_cfg(preset_or_config, overrides))
    validate_config(cfg)
    t0 = start_stamp(cfg)
    la = cfg.lever_arms
    body_T = {name: lever_arm_pose(arm[:3], arm[3:]) for name, arm in
              (("dvl", la.body_T_dvl), ("depth", la.body_T_depth), ("attitude", la.body_T_attitude),
               ("usbl", la.body_T_usbl), ("cam_left", la.body_T_cam_left))}
    calib = sirius_calibration(cfg.camera)
    body_T["cam_right"] = body_T["cam_left"] @ invert_pose(calib.right_T_left)

    hfov, vfov = field_of_view_rad(cfg.camera)
    plan = plan_survey(cfg.survey, footprint_at(cfg.survey.altitude_m, hfov, vfov), cfg.vehicle.speed_mps)
    (n0, n1), (e0, e1) = plan.area_ne
    wp = plan.waypoints_ne
    reach = cfg.terrain.margin_m + max(plan.footprint.across_m, plan.footprint.along_m)
    ext_n = (min(n0, wp[:, 0].min()) - reach, max(n1, wp[:, 0].max()) + reach)
    ext_e = (min(e0, wp[:, 1].min()) - reach, max(e1, wp[:, 1].max()) + reach)
    terrain = make_terrain(cfg.terrain, ext_n, ext_e, seed, survey_area=plan.area_ne)

    motion = fly(plan, terrain, cfg.vehicle, cfg.survey, body_T["cam_left"], t0, np.random.default_rng([seed, 2]))
    nav, errors = sample_sensors(motion, terrain, body_T, cfg.noise, np.random.default_rng([seed, 3]))

    # Stereo pairs on the camera's clock grid inside the imaging window (synchronised left and right).
    w0, w1 = motion.imaging_window_s
    k0 = int(np.ceil((w0 - t0) * cfg.camera.rate_hz - 1e-9))
    k1 = int(np.floor((w1 - t0) * cfg.camera.rate_hz + 1e-9))
    ti = t0 + np.arange(k0, k1 + 1) / cfg.camera.rate_hz
    ti = np.round(ti * 1000.0) / 1000.0  # ACFR names carry milliseconds
    nav.images = ImagePairs(ti, [image_name(t, "L") for t in ti], [image_name(t, "R") for t in ti])

    truth_body = Trajectory(motion.stamp_s, motion.pose(motion.stamp_s), meta={"frame": "body"})
    truth_cam = Trajectory(ti, motion.pose(ti) @ body_T["cam_left"], ids=np.arange(len(ti)),
                           meta={"frame": "cam_left"})

    stamp = _dt.datetime.fromtimestamp(t0, tz=_dt.timezone.utc)
    dive_name = f"r{stamp:%Y%m%d_%H%M%S}_{cfg.name}"
    raw_file = f"dRAWLOGS_cv/{cfg.name}.RAW.auv"
    spec = DiveSpec(
        origin=Origin(cfg.origin_latitude_deg, cfg.origin_longitude_deg), name=dive_name, vehicle="sirius",
        nav=NavSource(format="acfr_raw", files=(raw_file,)),
        # the renderer shifts its N-bit values to the top of 16 bits (simulation/render.py): full scale is 65535
        images=ImageSource(format="acfr", folder=f"i{stamp:%Y%m%d_%H%M%S}_cv", bayer="RGGB", white_level=65535.0),
        calibration=CalibrationSource(format="acfr_calib", file="calib/stereo.calib"),
        lever_arms=cfg.lever_arms, truth="truth",
        notes=f"simulated by seafloor simulate (preset {cfg.name}, seed {seed}); truth in truth/")
    logger.info("simulate_nav: %s seed %d: %.0f s of dive, %d body poses, %d pairs, %d DVL, %d USBL in %.1f s",
                cfg.name, seed, motion.stamp_s[-1] - motion.stamp_s[0], len(truth_body), len(ti),
                len(nav.dvl.stamp_s), 0 if nav.usbl is None else len(nav.usbl.stamp_s), time.perf_counter() - t_wall)
    return SimulatedNav(cfg, seed, truth_body, truth_cam, nav, body_T, cfg.noise, spec, calib, terrain, plan,
                        motion, errors, dive_name, raw_file)


def image_footprints(sim: SimulatedNav) -> list[np.ndarray]:
    """(4, 2) north/east corners of each left image on the seafloor (the plane at the depth below the camera)."""
    w, h = sim.calibration.image_size
    K_inv = np.linalg.inv(sim.calibration.K_left)
    corners = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [w - 0.5, h - 0.5, 1], [-0.5, h - 0.5, 1]]) @ K_inv.T
    out = []
    for T in sim.truth_cam.world_T_x:
        c = T[:3, 3]
        rays = corners @ T[:3, :3].T
        z = float(sim.terrain.depth_at(c[0], c[1]))
        s = (z - c[2]) / np.maximum(rays[:, 2], 1e-6)
        out.append((c + s[:, None] * rays)[:, :2])
    return out


@dataclass
class ImageHabitats:
    """The true habitat of each left image: the class covering most of its footprint on the seafloor."""

    class_index: np.ndarray  # (n,) int, index into simulation.terrain.HABITATS
    share: np.ndarray  # (n,) float, share of the footprint that class covers (0..1)
    shares: np.ndarray  # (n, C) float, share of the footprint of every class (rows sum to 1)


def footprint_points(sim: SimulatedNav, index: int, grid: tuple[int, int] = (32, 24)) -> np.ndarray:
    """(grid_w * grid_h, 2) north/east points where an even grid of left-image pixels sees the seafloor.

    The pixels' rays go through the calibration's lens model and meet the terrain's heightfield (a fixed-point
    iteration on the depth below each point, exact on flat ground and within millimetres on the simulator's gentle
    relief; steep walls, where it may not settle, hold a small part of any footprint).
    """
    import cv2

    calib = sim.calibration
    w, h = calib.image_size
    gw, gh = grid
    u, v = np.meshgrid((np.arange(gw) + 0.5) * w / gw - 0.5, (np.arange(gh) + 0.5) * h / gh - 0.5)
    uv = np.column_stack([u.ravel(), v.ravel()])
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), calib.K_left, calib.dist_left).reshape(-1, 2)
    T = sim.truth_cam.world_T_x[index]
    c = T[:3, 3]
    rays = np.column_stack([xy, np.ones(len(xy))]) @ T[:3, :3].T
    down = np.maximum(rays[:, 2], 1e-6)
    s = (float(sim.terrain.depth_at(c[0], c[1])) - c[2]) / down
    for _ in range(8):
        p = c + s[:, None] * rays
        s = (sim.terrain.depth_at(p[:, 0], p[:, 1]) - c[2]) / down
    return (c + s[:, None] * rays)[:, :2]


def image_habitats(sim: SimulatedNav, grid: tuple[int, int] = (32, 24)) -> ImageHabitats:
    """The true class of every left image, from its true pose, the calibration's field of view and the terrain's
    habitat weights: each footprint point takes the class of highest weight there (as truth/habitat.tif does per
    cell), and the image takes the class of most points (ties: the lower index)."""
    from simulation.terrain import HABITATS

    n = len(sim.truth_cam.world_T_x)
    shares = np.zeros((n, len(HABITATS)))
    for i in range(n):
        pts = footprint_points(sim, i, grid)
        cls = np.argmax(sim.terrain.habitat_weights_at(pts[:, 0], pts[:, 1]), axis=0)
        shares[i] = np.bincount(cls, minlength=len(HABITATS)) / len(cls)
    index = np.argmax(shares, axis=1) if n else np.zeros(0, int)
    return ImageHabitats(index, shares[np.arange(n), index], shares)


def image_classes_csv_text(sim: SimulatedNav) -> str:
    """truth/image_classes.csv: `image,class,class_index,share` per left image (share to 3 decimals)."""
    from simulation.terrain import HABITATS

    hab = image_habitats(sim)
    rows = ["image,class,class_index,share"]
    rows += [f"{name},{HABITATS[k]},{k},{s:.3f}" for name, k, s in zip(sim.images.left, hab.class_index, hab.share)]
    return "\n".join(rows) + "\n"


def realised_coverage(sim: SimulatedNav) -> dict:
    """Coverage of the plan's L x B rectangle by the images actually taken (true poses, seafloor below)."""
    from simulation.survey import polygon_coverage

    return polygon_coverage(sim.plan.area_corners_ne, image_footprints(sim))


def validate_config(cfg: SimConfig) -> None:
    """ConfigError naming the first setting that cannot be simulated."""
    from core.errors import ConfigError

    w, h = cfg.camera.width_px, cfg.camera.height_px
    if w < 16 or abs(h - round(1024 * w / 1360)) > 1:
        raise ConfigError(f"camera.width_px/height_px: {w}x{h} does not have the Sirius aspect ratio 1360:1024 "
                          f"(e.g. 340x256, 680x512, 1360x1024)")
    positive = {"vehicle.speed_mps": cfg.vehicle.speed_mps, "vehicle.rate_hz": cfg.vehicle.rate_hz,
                "vehicle.vertical_speed_mps": cfg.vehicle.vertical_speed_mps,
                "vehicle.altitude_tau_s": cfg.vehicle.altitude_tau_s, "camera.rate_hz": cfg.camera.rate_hz,
                "camera.focal_px": cfg.camera.focal_px, "noise.dvl_rate_hz": cfg.noise.dvl_rate_hz,
                "noise.depth_rate_hz": cfg.noise.depth_rate_hz, "noise.attitude_rate_hz": cfg.noise.attitude_rate_hz,
                "noise.usbl_interval_s": cfg.noise.usbl_interval_s, "noise.gps_rate_hz": cfg.noise.gps_rate_hz,
                "terrain.cell_m": cfg.terrain.cell_m, "survey.turn_radius_m": cfg.survey.turn_radius_m,
                "survey.length_m": cfg.survey.length_m, "survey.width_m": cfg.survey.width_m}
    for key, value in positive.items():
        if not value > 0:
            raise ConfigError(f"{key}: must be positive, got {value}")
    if not 0.3 <= cfg.survey.altitude_m <= 20:
        raise ConfigError(f"survey.altitude_m: {cfg.survey.altitude_m} m is outside 0.3-20 m")
    if not 0 <= cfg.survey.side_overlap < 0.95:
        raise ConfigError(f"survey.side_overlap: {cfg.survey.side_overlap} must be in [0, 0.95)")
    if cfg.survey.lines < 0 or cfg.survey.repeats < 1:
        raise ConfigError("survey.lines must be >= 0 and survey.repeats >= 1")
    try:
        start_stamp(cfg)
    except ValueError:
        raise ConfigError(f"start_time_utc: {cfg.start_time_utc!r} is not an ISO 8601 time") from None


def _merge_cfg(cfg: SimConfig, overrides: dict) -> dict:
    from core.dataclass_yaml import merge, to_dict

    return merge(to_dict(cfg), overrides)
