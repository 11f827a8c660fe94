"""Write a simulated dive as an ACFR-layout dive folder, plus its ground truth.

    <out>/dive.yaml                          core/dive_spec.py schema (dump_dive_spec)
    <out>/dRAWLOGS_cv/<name>.RAW.auv         core.formats.acfr_raw.write_raw_auv (RDI, PAROSCI, PHINS_COMPASS,
                                             SSBL_FIX, GPS_FIX, VIS lines)
    <out>/calib/stereo.calib                 core.formats.acfr_calib.write_acfr_calib (57 numbers)
    <out>/i<YYYYMMDD_HHMMSS>_cv/PR_..._LC16.tif, _RC16.tif   16-bit TIFF: 12-bit values << 4; left RGGB, right grey
    <out>/truth/camera_poses.tum             world_T_cam_left per pair (TUM), world = local NED of the origin
    <out>/truth/body_poses.tum               world_T_body at 10 Hz
    <out>/truth/terrain.ply                  the seafloor mesh the images were rendered from (local NED, m, float32,
                                             vertex colours = albedo)
    <out>/truth/texture_ortho.tif            RGB uint8 linear albedo x 255, GeoTIFF
    <out>/truth/habitat.tif                  uint8 class (0 sand, 1 rubble, 2 reef, 3 rock), GeoTIFF
    <out>/truth/image_classes.csv            per left image: image,class,class_index,share (dives with images)
    <out>/truth/bathymetry.tif               float32 seafloor depth (m, positive down), GeoTIFF
    <out>/truth/noise.yaml                   the noise configuration used and the realised errors
    <out>/truth/plan.csv, plan.geojson       the survey plan and its predicted coverage
    <out>/truth/coverage.json                coverage of the L x B area: predicted by the plan, realised by the images
    <out>/truth/sim_config.yaml              the full SimConfig and seed (used to resume an interrupted run)

The GeoTIFFs use the dive's local transverse Mercator (core.geo.LocalFrame.proj4: +proj=tmerc through the
origin), whose easting/northing are exactly the local frame's east/north, so a pixel's centre is
(north, east) = (n_max - (row + 0.5) cell, e_min + (col + 0.5) cell).

Every file is written atomically. Re-running into the same folder with the same configuration and seed resumes:
the navigation and truth files are rewritten (cheap) and only missing images are rendered. A folder made with a
different configuration is refused.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from core.atomic import atomic_path, atomic_write_text
from core.errors import DiveLayoutError
from simulation.config import SimConfig

logger = logging.getLogger(__name__)


def write_dive(out: str | os.PathLike, preset_or_config: str | SimConfig = "tiny", seed: int = 0,
               overrides: dict | None = None, images: bool | None = None, workers: int | None = None,
               progress: bool = True) -> Path:
    """Simulate and write a dive folder; returns its path. See the module docstring for the layout."""
    from simulation.dive import simulate_nav

    sim = simulate_nav(preset_or_config, seed, overrides)
    return write_simulated(out, sim, sim.config.images if images is None else images, workers, progress)


def write_simulated(out: str | os.PathLike, sim, images: bool = True, workers: int | None = None,
                    progress: bool = True) -> Path:
    """Write an in-memory SimulatedNav as a dive folder (resuming a partial one made with the same settings)."""
    import yaml

    t_wall = time.perf_counter()
    out = Path(out)
    cfg, seed = sim.config, sim.seed
    marker = out / "truth" / "sim_config.yaml"
    config_text = yaml.safe_dump({"seed": seed, "config": config_record(cfg)}, sort_keys=False)
    if out.exists() and any(out.iterdir()):
        if not marker.exists():
            raise DiveLayoutError(f"{out}: exists and is not a simulated dive; choose an empty or new folder")
        if marker.read_text(encoding="utf-8") != config_text:
            raise DiveLayoutError(f"{out}: holds a dive simulated with other settings or seed; remove it or choose "
                                  "another folder")
        # A killed run (SIGKILL, power) can leave atomic_path's temporaries: `.<stem>.<random>.tmp<suffix>`.
        stale = [p for p in out.rglob(".*.tmp*") if p.is_file()]
        for p in stale:
            p.unlink()
        logger.info("simulate: resuming into %s (%d stale temporary files removed)", out, len(stale))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(marker, config_text)
    write_nav_files(out, sim)
    write_truth(out, sim)
    n_rendered = 0
    if images:
        from simulation.dive import image_classes_csv_text

        atomic_write_text(out / "truth" / "image_classes.csv", image_classes_csv_text(sim))
        n_rendered = write_images(out, sim, workers or cfg.render.workers, progress)
    logger.info("simulate: %s -> %s: %d pairs (%d rendered now), %d DVL pings, in %.1f s", cfg.name, out,
                len(sim.images), n_rendered, len(sim.nav.dvl.stamp_s), time.perf_counter() - t_wall)
    return out


# Settings added after dives were first written, left out of sim_config.yaml while at their defaults: a dive made
# before them then keeps its truth byte-identical and still resumes (reading the record fills in the defaults).
_RECORDED_UNLESS_DEFAULT = {"terrain": ("habitat_layout", "zone_size_m", "zone_border_m", "zone_warp_m")}


def config_record(cfg: SimConfig) -> dict:
    """The SimConfig as sim_config.yaml records it (see _RECORDED_UNLESS_DEFAULT)."""
    from core.dataclass_yaml import to_dict

    data = to_dict(cfg)
    defaults = to_dict(SimConfig())
    for section, keys in _RECORDED_UNLESS_DEFAULT.items():
        for key in keys:
            if data[section][key] == defaults[section][key]:
                del data[section][key]
    return data


def write_nav_files(out: Path, sim) -> None:
    """dive.yaml, the RAW.auv log and the calibration."""
    import yaml

    from core.dive_spec import dump_dive_spec
    from core.formats.acfr_calib import write_acfr_calib
    from core.formats.acfr_raw import write_raw_auv
    from core.geo import LocalFrame

    header = (f"# Simulated Sirius-style dive (seafloor simulate, preset {sim.config.name}, seed {sim.seed}).\n"
              "# Ground truth is in truth/ (see docs/simulation.md).\n")
    atomic_write_text(out / "dive.yaml", header + yaml.safe_dump(dump_dive_spec(sim.spec), sort_keys=False,
                                                                  default_flow_style=None))
    frame = LocalFrame(sim.config.origin_latitude_deg, sim.config.origin_longitude_deg)
    write_raw_auv(out / sim.raw_file, sim.nav, local_frame=frame)
    write_acfr_calib(out / sim.spec.calibration.file, sim.calibration)


def write_truth(out: Path, sim) -> None:
    import yaml

    from core.trajectory import write_tum
    from core.dataclass_yaml import to_dict
    from core.geo import LocalFrame
    from simulation.survey import plan_csv_text, plan_geojson_text

    truth = out / "truth"
    write_tum(truth / "camera_poses.tum", sim.truth_cam)
    write_tum(truth / "body_poses.tum", sim.truth_body)
    e = sim.errors
    noise = {
        "config": to_dict(sim.noise),
        "seed": sim.seed,
        "realised": {
            "dvl_scale_error": float(e.dvl_scale_error),
            "compass_deviation_model": e.deviation_model(),
            "compass_deviation_coefficients_deg_at_start": [float(np.degrees(c)) for c in
                                                            (e.deviation_coefficients[0] if len(
                                                                e.deviation_coefficients) else np.zeros(5))],
            "compass_deviation_rms_deg": float(np.degrees(np.sqrt(np.mean(e.compass_deviation_rad ** 2)))),
            "compass_deviation_max_deg": float(np.degrees(np.abs(e.compass_deviation_rad).max()))
            if len(e.compass_deviation_rad) else 0.0,
            "usbl_outliers": int(e.usbl_outlier.sum()),
            "usbl_fixes": int(len(e.usbl_outlier)),
            "dvl_dropout_pings": int(e.dvl_dropout.sum()),
            "dvl_pings": int(len(e.dvl_dropout)),
        },
        "lever_arms": to_dict(sim.config.lever_arms),
    }
    atomic_write_text(truth / "noise.yaml", yaml.safe_dump(noise, sort_keys=False))
    frame = LocalFrame(sim.config.origin_latitude_deg, sim.config.origin_longitude_deg)
    atomic_write_text(truth / "plan.csv", plan_csv_text(sim.plan, frame.to_lat_lon))
    atomic_write_text(truth / "plan.geojson", plan_geojson_text(sim.plan, frame.to_lat_lon))
    from simulation.dive import realised_coverage

    coverage = {"predicted_by_plan": sim.plan.coverage, "realised_by_images": realised_coverage(sim)}
    atomic_write_text(truth / "coverage.json", json.dumps(coverage, indent=1) + "\n")
    write_terrain_ply(truth / "terrain.ply", sim.terrain)
    write_rasters(truth, sim.terrain, frame.proj4)


def write_terrain_ply(path: Path, terrain) -> None:
    """Binary little-endian PLY: float32 x y z (NED, m), uchar RGB (albedo), triangles."""
    from core.formats.ply import write_ply

    vertices, faces = terrain.mesh()
    gsd = terrain.cell_m
    rgb = np.empty((len(vertices), 3), np.float32)
    for i in range(0, len(vertices), 1 << 20):
        rgb[i:i + (1 << 20)] = terrain.albedo(vertices[i:i + (1 << 20), 0], vertices[i:i + (1 << 20), 1], gsd, 2.0)
    c8 = np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)
    write_ply(path, vertices, faces, c8, coord="float",
              comment="seafloor simulate: true terrain, local NED (x north, y east, z down), metres")


def write_rasters(truth: Path, terrain, proj4: str) -> None:
    """texture_ortho.tif, habitat.tif and bathymetry.tif as GeoTIFFs in the local TM CRS."""
    from rasterio.transform import from_origin

    from core.formats.geotiff import write_geotiff

    n_max = terrain.north0_m + terrain.cell_m * (terrain.shape[0] - 1)
    # Terrain grid: cell centres at the grid nodes, north up (row 0 = northmost).
    tf = from_origin(terrain.east0_m - terrain.cell_m / 2, n_max + terrain.cell_m / 2, terrain.cell_m,
                     terrain.cell_m)
    write_geotiff(truth / "habitat.tif", terrain.habitat[::-1], proj4, tf,
                  tags={"classes": "0=sand,1=rubble,2=reef,3=rock"})
    write_geotiff(truth / "bathymetry.tif", terrain.depth_m[::-1].astype(np.float32), proj4, tf,
                  tags={"units": "m, depth positive down"})
    # Texture: finer than the terrain grid.
    ext_n = terrain.cell_m * (terrain.shape[0] - 1)
    ext_e = terrain.cell_m * (terrain.shape[1] - 1)
    cell = max(0.01, max(ext_n, ext_e) / 3000.0)
    nr, nc = int(ext_n / cell), int(ext_e / cell)
    top = terrain.north0_m + nr * cell
    tf = from_origin(terrain.east0_m, top, cell, cell)
    img = np.empty((3, nr, nc), np.uint8)
    east = terrain.east0_m + (np.arange(nc) + 0.5) * cell
    rows_per = max(1, (1 << 20) // max(nc, 1))
    for r0 in range(0, nr, rows_per):
        r1 = min(nr, r0 + rows_per)
        north = top - (np.arange(r0, r1) + 0.5) * cell
        N, E = np.meshgrid(north, east, indexing="ij")
        a = terrain.albedo(N.ravel(), E.ravel(), cell, 2.0).reshape(r1 - r0, nc, 3)
        img[:, r0:r1] = np.clip(np.round(a * 255), 0, 255).astype(np.uint8).transpose(2, 0, 1)
    write_geotiff(truth / "texture_ortho.tif", img, proj4, tf, photometric="RGB",
                  tags={"units": "linear albedo x 255", "ground_sample_distance_m": str(cell)})


# ------------------------------------------------------------------------------------------------------- images

_WORKER: dict = {}


def _init_worker(terrain, calib, render_cfg, altitude_m, bits, seed) -> None:
    from simulation.render import Renderer

    _WORKER["renderer"] = Renderer(terrain, calib, render_cfg, altitude_m, bits, seed)


def _render_and_write(job: tuple) -> int:
    """Render pair `index` at its pose and write both TIFFs (atomically); runs in a worker or in process."""
    import cv2

    index, world_T_cam, world_R_body, left_path, right_path = job
    pair = _WORKER["renderer"].render(world_T_cam, world_R_body, index)
    for path, img in ((left_path, pair.left_bayer16), (right_path, pair.right16)):
        with atomic_path(path) as tmp:
            # Uncompressed, as a camera logger writes raw frames. OpenCV's default (LZW) hardly shrinks noisy
            # 16-bit sensor data and makes every read of the image decode it (docs/performance.md)
            if not cv2.imwrite(str(tmp), img, [cv2.IMWRITE_TIFF_COMPRESSION, cv2.IMWRITE_TIFF_COMPRESSION_NONE]):
                raise OSError(f"{path}: cv2.imwrite failed")
    return index


def write_images(out: Path, sim, workers: int = 1, progress: bool = True, only: list[int] | None = None) -> int:
    """Render and write the pairs (all, or the indices in `only`) whose two images are not both on disk yet.

    Returns how many pairs were rendered."""
    folder = out / sim.spec.images.folder
    folder.mkdir(parents=True, exist_ok=True)
    im = sim.images
    R_body = sim.motion.rotation(im.stamp_s)
    jobs = [(i, sim.truth_cam.world_T_x[i], R_body[i], folder / im.left[i], folder / im.right[i])
            for i in (range(len(im)) if only is None else only)
            if not ((folder / im.left[i]).exists() and (folder / im.right[i]).exists())]
    if not jobs:
        return 0
    args = (sim.terrain, sim.calibration, sim.config.render, sim.config.survey.altitude_m, sim.config.camera.bits,
            sim.seed)
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc="render pairs", unit="pair", disable=not progress)
    if workers <= 1:
        _init_worker(*args)
        try:
            for job in jobs:
                _render_and_write(job)
                bar.update()
        finally:
            _WORKER.clear()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: OpenCV's and Open3D's threads deadlock a forked child.
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=args) as pool:
            for _ in pool.map(_render_and_write, jobs, chunksize=4):
                bar.update()
    bar.close()
    return len(jobs)
