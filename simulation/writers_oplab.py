"""Write a dive (any layout seafloor reads, e.g. a simulated ACFR one) as an oplab_pipeline dive folder.

    <out>/mission.yaml               version 1: origin, sensor nodes pointing at nav/nav_standard.json, image node
                                     (acfr_standard, cameras LC and RC in one folder)
    <out>/vehicle.yaml               version 2: origin, ins, dvl, depth, usbl, LC, RC (the dive's lever arms)
    <out>/nav/nav_standard.json      every reading as oplab's parsed records (core.formats.oplab), image records too
    <out>/image/<images folder>/     the image files (hard links where the file system allows, else copies)
    <out>/calibration/stereo.yaml    OpenCV FileStorage, oplab's left/right/extrinsics layout
    <out>/truth/                     copied from the source dive, so that `seafloor evaluate` works

oplab's velocity and orientation records are the vehicle's (it removes the DVL's and INS's mountings when it
parses), so the writer rotates DVL velocities into body axes and vehicle.yaml keeps the mountings for reference.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import numpy as np

from core.errors import DiveLayoutError

logger = logging.getLogger(__name__)


def _node(arm) -> dict:
    x, y, z, r, p, w = (float(v) for v in arm)
    return {"surge_m": x, "sway_m": y, "heave_m": z, "roll_deg": r, "pitch_deg": p, "yaw_deg": w}


def write_oplab_dive(source: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the dive at `source` as an oplab dive folder `out` (module doc); returns `out`."""
    import yaml

    from core.atomic import atomic_write_text
    from core.dive_spec import load_dive_spec, locate_dive_spec
    from core.formats.acfr_images import parse_acfr_image_name
    from core.formats.load import load_calibration, load_nav
    from core.formats.oplab import NAV_STANDARD, nav_standard_records, write_nav_standard
    from core.formats.opencv_yaml import write_opencv_stereo_yaml
    from core.frames import lever_arm_pose

    source, out = Path(source), Path(out)
    spec = load_dive_spec(locate_dive_spec(source))
    if out.exists() and any(out.iterdir()):
        raise DiveLayoutError(f"{out}: exists and is not empty; give a new folder")
    nav = load_nav(source, spec)
    calib = load_calibration(source, spec)
    lv = spec.lever_arms
    R_dvl = lever_arm_pose(lv.body_T_dvl[:3], lv.body_T_dvl[3:])[:3, :3]
    nav.dvl.velocity_body_mps = nav.dvl.velocity_body_mps @ R_dvl.T  # DVL axes -> vehicle axes, as oplab parses
    image_dir = f"image/{Path(spec.images.folder).name}"
    (out / image_dir).mkdir(parents=True, exist_ok=True)
    right_t = None
    if nav.images is not None:
        im = nav.images
        right_t = []
        keep = [k for k in range(len(im)) if (source / spec.images.folder / im.left[k]).is_file()
                and (source / spec.images.folder / im.right[k]).is_file()]
        if len(keep) < len(im):
            logger.warning("write_oplab_dive: %d of %d pairs left out: their images are not on disk",
                           len(im) - len(keep), len(im))
            from core.measurements import ImagePairs

            im = nav.images = ImagePairs(im.stamp_s[keep], [im.left[k] for k in keep], [im.right[k] for k in keep])
        for l, r, t in zip(im.left, im.right, im.stamp_s):
            try:
                right_t.append(parse_acfr_image_name(r)[0] + spec.time_offsets_s.images)
            except ValueError:
                right_t.append(float(t))
            for name in (l, r):
                src, dst = source / spec.images.folder / name, out / image_dir / Path(name).name
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copy2(src, dst)
    records = nav_standard_records(nav, None if nav.images is None else [Path(n).name for n in nav.images.left],
                                   None if nav.images is None else [Path(n).name for n in nav.images.right],
                                   right_t)
    write_nav_standard(out / NAV_STANDARD, records)
    nodes = {k: {"format": "nav_standard", "filepath": "nav/", "filename": "nav_standard.json", "timezone": "utc",
                 "timeoffset": 0.0, "origin": o}
             for k, o in (("velocity", "dvl"), ("orientation", "ins"), ("depth", "depth"), ("altitude", "dvl"),
                          ("usbl", "usbl"))}
    bayer = str(spec.images.bayer).lower()
    mission = {"version": 1,
               "origin": {"latitude": float(spec.origin.latitude_deg), "longitude": float(spec.origin.longitude_deg),
                          "coordinate_reference_system": "wgs84", "date": "2024/05/12"},
               **nodes,
               "image": {"format": "acfr_standard", "timezone": "utc", "timeoffset": 0.0,
                         "cameras": [{"name": "LC", "type": "grayscale" if bayer == "none" else f"bayer_{bayer}",
                                      "bit_depth": 16, "path": image_dir},
                                     {"name": "RC", "type": "grayscale", "bit_depth": 16, "path": image_dir}]}}
    atomic_write_text(out / "mission.yaml", "# oplab mission.yaml written by seafloor (simulation.writers_oplab)\n"
                      + yaml.safe_dump(mission, sort_keys=False))
    left_T_right = np.linalg.inv(calib.right_T_left)
    body_T_right = lever_arm_pose(lv.body_T_cam_left[:3], lv.body_T_cam_left[3:]) @ left_T_right
    from core.frames import matrix_to_rpy

    rc = list(body_T_right[:3, 3]) + list(np.degrees(matrix_to_rpy(body_T_right[:3, :3])))
    vehicle = {"version": 2, "origin": _node([0] * 6), "ins": _node(lv.body_T_attitude), "dvl": _node(lv.body_T_dvl),
               "depth": _node(lv.body_T_depth), "usbl": _node(lv.body_T_usbl), "LC": _node(lv.body_T_cam_left),
               "RC": _node(rc)}
    atomic_write_text(out / "vehicle.yaml", "# oplab vehicle.yaml written by seafloor (simulation.writers_oplab)\n"
                      + yaml.safe_dump(vehicle, sort_keys=False))
    (out / "calibration").mkdir(exist_ok=True)
    write_opencv_stereo_yaml(out / "calibration" / "stereo.yaml", calib, "oplab", "LC", "RC")
    if (source / "truth").is_dir():
        shutil.copytree(source / "truth", out / "truth")
    logger.info("write_oplab_dive: %d nav_standard records -> %s", len(records), out)
    return out
