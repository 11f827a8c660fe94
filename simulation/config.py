"""Configuration of the dive simulator: one frozen dataclass per part, a docstring under each field.

`SimConfig` is what `seafloor simulate --preset NAME --set section.key=value` builds: presets (simulation/presets.py)
are nested dicts of overrides applied to these code defaults with `core.dataclass_yaml.from_dict`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from core.dive_spec import LeverArms


@dataclass(frozen=True)
class TerrainConfig:
    cell_m: float = 0.03
    """Grid spacing of the heightfield (and of the truth mesh terrain.ply)."""
    margin_m: float = 4.0
    """Extra seafloor modelled around the survey area on every side (the camera sees beyond the lines)."""
    base_depth_m: float = 30.0
    """Seafloor depth at the survey centre (positive down)."""
    slope_deg: float = 1.0
    """Regional slope of the seafloor."""
    slope_azimuth_deg: float = 30.0
    """Direction of steepest descent, clockwise from north."""
    undulation_m: float = 0.3
    """Amplitude of the broad (5-20 m) undulation of the sand plain."""
    mounds_per_100m2: float = 1.2
    """Density of relict reef mounds."""
    min_mounds: int = 1
    """At least this many mounds, placed within the survey area (so a small area still has relief)."""
    mound_height_m: tuple[float, float] = (0.5, 2.0)
    """Range of mound heights above the plain."""
    mound_radius_m: tuple[float, float] = (1.0, 3.5)
    """Range of mound radii (the reef cap; the rubble skirt extends about 1.6 times further)."""
    mound_profile: Literal["dome", "reef"] = "dome"
    """Shape of the mounds: "dome" (rounded relict mounds, slopes mostly under 45 deg) or "reef" (bommies: a lobed
    outline, near-vertical outer walls up to a terrace, a second stepped wall to a low-domed top; a height field has
    no true overhang, so the walls rise over `mound_wall_m` horizontally, 85-89 deg on a 2-3 cm grid)."""
    mound_wall_m: float = 0.06
    """reef: horizontal width over which a wall rises (the smaller, the steeper; about two grid cells or more)."""
    mound_spacing_m: float = 0.0
    """reef: mound outlines at least this far apart (rejection sampling), so that bommies stand apart on sand
    (0: placed independently, may merge)."""
    rubble_height_m: float = 0.05
    """Amplitude of the rubble (cobble-sized bumps) on the mound skirts and rubble patches."""
    ripple_wavelength_m: float = 0.45
    """Wavelength of the sand ripples."""
    ripple_height_m: float = 0.025
    """Crest-to-mean height of the sand ripples."""
    ripple_azimuth_deg: float = 60.0
    """Direction the ripple crests run along, clockwise from north (it wanders by about 20 deg)."""
    rock_fraction: float = 0.08
    """Fraction of the plain covered by flat rock outcrops."""
    rubble_fraction: float = 0.12
    """Fraction of the plain covered by rubble patches (besides the mound skirts)."""
    habitat_layout: Literal["mounds", "zones"] = "mounds"
    """How the habitat classes are laid out: "mounds" (a sand plain with reef on the mounds, rubble skirts and
    rubble/rock patches: mostly sand) or "zones" (large zones of each class in comparable shares, for habitat
    classification: a jittered 2 x 2 tiling of `zone_size_m` zones, each class once per 2 x 2 block, borders warped
    by smooth noise and blended over `zone_border_m`; the mounds, rubble and rock patches then set only relief)."""
    zone_size_m: float = 8.0
    """zones: side of one habitat zone (about 5 image footprints at 2 m, so most images see one class)."""
    zone_border_m: float = 0.3
    """zones: width over which neighbouring zones' classes blend."""
    zone_warp_m: float = 0.6
    """zones: amplitude of the smooth displacement that makes the zone borders irregular."""


@dataclass(frozen=True)
class SurveyConfig:
    pattern: Literal["lawnmower", "square"] = "lawnmower"
    """lawnmower: parallel lines over length x width (plus cross lines when cross_lines); square: one loop."""
    length_m: float = 12.0
    """L: extent of the area along the first lines' heading."""
    width_m: float = 12.0
    """B: extent of the area across the first lines."""
    centre_north_m: float = 0.0
    """Centre of the area, north of the dive origin."""
    centre_east_m: float = 0.0
    """Centre of the area, east of the dive origin."""
    line_heading_deg: float = 0.0
    """Heading of the first line, clockwise from north."""
    lines: int = 0
    """Number of lines (each way when cross_lines); 0: as many as the footprint and side_overlap need."""
    side_overlap: float = 0.3
    """Wanted overlap of neighbouring swaths when lines = 0 (0.3 = 30 %)."""
    cross_lines: bool = True
    """Fly a second lawnmower at right angles after the first (a grid, as on Sirius dive 5)."""
    repeats: int = 1
    """Fly the whole pattern this many times (alternating direction), e.g. to fill a long dive."""
    turn_radius_m: float = 1.0
    """Radius of the arcs that join the legs (reduced where the legs are too short for it)."""
    loop_overrun_m: float = 1.0
    """square pattern: distance flown past the start along the first side, so the loop overlaps itself."""
    altitude_m: float = 2.0
    """Wanted height of the left camera above the seafloor below it."""


@dataclass(frozen=True)
class VehicleConfig:
    speed_mps: float = 0.5
    """Speed over ground along the plan."""
    rate_hz: float = 10.0
    """Rate of the truth body trajectory (sensors sample a smooth interpolant of it)."""
    descend: bool = True
    """Start at the surface, descend to altitude and ascend at the end; False: start and end at altitude."""
    surface_time_s: float = 30.0
    """Time spent at the surface before the descent and after the ascent (GPS fixes then)."""
    vertical_speed_mps: float = 0.5
    """Maximum descent/ascent and altitude-following rate."""
    altitude_tau_s: float = 2.5
    """Time constant of the altitude (depth) controller's lag."""
    heading_tau_s: float = 1.5
    """Time constant of the heading controller's lag behind the path direction."""
    heading_wobble_deg: float = 1.0
    """Amplitude of the slow yaw oscillation about the commanded heading (crab)."""
    roll_amplitude_deg: float = 0.8
    """Amplitude of the small roll motion."""
    pitch_amplitude_deg: float = 0.6
    """Amplitude of the small pitch motion (plus the pitch that climbing needs)."""
    lead_in_s: float = 2.0
    """Seconds of hovering at the first waypoint before moving (lets the filters settle)."""


@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 1360
    """Width of the images written (the Sirius sensor is 1360; smaller widths scale the calibration)."""
    height_px: int = 1024
    """Height of the images written (the Sirius sensor is 1024)."""
    focal_px: float = 1720.0
    """Focal length at the full 1360 x 1024 resolution (about 43 x 33 deg field of view)."""
    baseline_m: float = 0.07
    """Distance between the left and right camera centres (right is to starboard)."""
    rate_hz: float = 2.0
    """Stereo pair rate."""
    distortion_left: tuple[float, float, float, float, float] = (-0.045, 0.09, 0.0004, -0.0003, 0.0)
    """Left lens distortion k1 k2 p1 p2 k3 (OpenCV)."""
    distortion_right: tuple[float, float, float, float, float] = (-0.040, 0.08, -0.0002, 0.0003, 0.0)
    """Right lens distortion k1 k2 p1 p2 k3 (OpenCV)."""
    right_rpy_deg: tuple[float, float, float] = (0.15, -0.2, 0.1)
    """Small rotation of the right camera relative to the left (roll, pitch, yaw about the left camera axes)."""
    bits: int = 12
    """Sensor bit depth; values are scaled into 16-bit TIFFs as ACFR does (value << 4)."""


@dataclass(frozen=True)
class RenderConfig:
    ideal: bool = False
    """Noise-free ideal rendering: the pixel is the texture albedo (no strobes, water, vignetting or noise)."""
    strobe_offset_m: float = 0.75
    """Distance of the two strobes from the camera, fore and aft along the body x axis."""
    attenuation_per_m: tuple[float, float, float] = (0.45, 0.12, 0.10)
    """Water attenuation coefficient per channel (R, G, B); red is lost first."""
    backscatter: tuple[float, float, float] = (0.015, 0.05, 0.06)
    """Veiling light per channel at infinite range, as a fraction of full scale."""
    vignetting: float = 0.35
    """Fractional brightness loss at the image corners (cos^4-like falloff)."""
    exposure: float = 0.45
    """Mean brightness (fraction of full scale) of a mid-grey seafloor at 2 m; fixed gain, as strobed cameras are."""
    full_well_e: float = 12000.0
    """Electrons at full scale; sets the shot noise."""
    read_noise_dn: float = 2.5
    """Read noise in 12-bit digital numbers."""
    min_wavelength_px: float = 3.0
    """Texture octaves shorter than this many pixels on the ground are left out (band limit, like mipmapping)."""
    workers: int = 1
    """Processes rendering pairs in parallel (spawned); 1 renders in this process."""


@dataclass(frozen=True)
class NoiseConfig:
    enabled: bool = True
    """False: every sensor is perfect (no noise, bias, deviation, outliers or dropouts); for truth tests."""
    dvl_rate_hz: float = 5.0
    """DVL bottom-track ping rate."""
    dvl_sigma_mps: float = 0.003
    """White noise on each DVL velocity component (Williams et al. 2010, Table II)."""
    dvl_scale_error: float = 0.003
    """Scale factor error of the DVL velocities (0.003 = 0.3 %)."""
    dvl_dropouts_per_hour: float = 0.0
    """Bottom-lock dropouts per hour of bottom time (valid=False for their duration)."""
    dvl_dropout_mean_s: float = 8.0
    """Mean duration of a dropout."""
    depth_rate_hz: float = 2.0
    """Pressure sensor rate."""
    depth_sigma_m: float = 0.005
    """White noise on depth."""
    attitude_rate_hz: float = 10.0
    """Attitude (compass, roll, pitch) rate."""
    roll_pitch_sigma_deg: float = 0.25
    """White noise on roll and pitch."""
    heading_sigma_deg: float = 1.0
    """White noise on heading."""
    compass_deviation_deg: float = 2.0
    """Amplitude of the heading-dependent compass deviation (hard iron: once per turn, soft iron: twice)."""
    compass_bias_deg: float = 0.0
    """Constant heading offset added to the deviation (a misaligned compass); 0 = none, as the defaults had."""
    compass_deviation_drift_s: float = 1800.0
    """Time scale on which the deviation coefficients drift (they wander by about half their size)."""
    usbl_interval_s: float = 6.0
    """Time between USBL fixes."""
    usbl_range_sigma_m: float = 5.0
    """Slant range noise of the USBL, along the line of sight (Williams et al. 2010, Table II)."""
    usbl_bearing_sigma_deg: float = 5.0
    """Bearing noise of the USBL."""
    usbl_outlier_fraction: float = 0.03
    """Fraction of USBL fixes that are gross outliers (multipath), off by tens of metres."""
    usbl_outlier_m: float = 40.0
    """Typical size of a USBL outlier."""
    ship_standoff_m: float = 15.0
    """Typical horizontal distance of the ship from the vehicle (it drifts around it)."""
    gps_rate_hz: float = 1.0
    """GPS fix rate while the vehicle is at the surface."""
    gps_sigma_m: float = 2.5
    """GPS horizontal noise."""


@dataclass(frozen=True)
class SimConfig:
    name: str = "sim"
    """Dive name; the dive's date and time are appended (ACFR style r<YYYYMMDD_HHMMSS>_<name>)."""
    origin_latitude_deg: float = -33.84
    """WGS84 latitude of the dive origin (local NED frame)."""
    origin_longitude_deg: float = 151.26
    """WGS84 longitude of the dive origin."""
    start_time_utc: str = "2024-05-12T03:15:00"
    """UTC time of the first sample (ISO 8601)."""
    images: bool = True
    """Render and write stereo images (False: navigation only; image times and names are still made)."""
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    """Seafloor."""
    survey: SurveyConfig = field(default_factory=SurveyConfig)
    """Survey plan."""
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    """Vehicle motion."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Stereo camera."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """Image formation."""
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    """Navigation sensor noise."""
    lever_arms: LeverArms = field(default_factory=lambda: LeverArms(
        body_T_dvl=(0.35, 0.0, 0.45, 0.0, 0.0, 0.0),
        body_T_depth=(-0.45, 0.1, -0.15, 0.0, 0.0, 0.0),
        body_T_attitude=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        body_T_usbl=(-0.6, 0.0, -0.35, 0.0, 0.0, 0.0),
        body_T_cam_left=(0.6, -0.035, 0.45, 0.0, 0.0, 90.0)))
    """Sensor positions on the vehicle, body_T_sensor as [x, y, z, roll_deg, pitch_deg, yaw_deg]."""
