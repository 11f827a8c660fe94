"""`seafloor init` and `seafloor check` for dives from other vehicles: oplab_pipeline dives and ROS 1/2 bags.

`detect_oplab` and `detect_rosbag` fill in a pipeline.inspect_dive.Detection (what dive.yaml will say, with a note
per choice, REVIEW where it was a guess); `source_stats` gives check its per-file (oplab) or per-topic (bag)
counts, rates and gaps. The readers are core.formats.oplab and core.formats.rosbag.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from core.errors import SeafloorError

logger = logging.getLogger(__name__)

ROS_KEYS = ("dvl", "altitude", "depth", "attitude", "usbl", "gps", "image_left", "image_right", "camera_info_left",
            "camera_info_right")


def _rel(p: Path, root: Path) -> str:
    return p.relative_to(root).as_posix() if p != root else "."


def find_bags(root: Path, files: list[Path]) -> list[Path]:
    """The ROS bags of a dive folder: the folder itself when it is a ROS 2 bag, else the bags in it (not inside
    another bag)."""
    from core.formats.rosbag import is_bag

    if is_bag(root):
        return [root]
    bags = [p for p in files if is_bag(p)]
    return [b for b in bags if not any(o != b and o in b.parents for o in bags)]


def detect_oplab(det, files: list[Path], root: Path, origin, vehicle) -> bool:
    """An oplab dive: mission.yaml with a nav_standard.json (nav/ first, else anywhere in the dive)."""
    from core.formats.oplab import NAV_STANDARD, image_layout, read_mission_yaml

    mission = root / "mission.yaml"
    if not mission.is_file():
        return False
    js = root / NAV_STANDARD
    if not js.is_file():
        found = [p for p in files if p.is_file() and p.name == "nav_standard.json"]
        if not found:
            det.notes.append("oplab: mission.yaml but no nav_standard.json (run oplab's `auv_nav parse` first); "
                             "looking for other layouts")
            return False
        js = found[0]
    m = read_mission_yaml(mission)
    det.nav_format, det.nav_files = "oplab", [_rel(mission, root), _rel(js, root)]
    det.notes.append(f"nav: oplab mission.yaml (version {m.version}) and {_rel(js, root)}")
    det.images_format = "oplab"
    folder, sub = image_layout(m)
    det.images_folder = folder
    cams = ", ".join(f"{c.name} ({c.type or 'type?'}) {c.path}" for c in m.cameras[:2]) or "none"
    det.notes.append(f"images: mission.yaml cameras {cams} (format {m.image_format or '?'}); camera 1 is the left")
    first = m.cameras[0].type.lower() if m.cameras else ""
    det.bayer = first.split("_", 1)[1].upper() if first.startswith("bayer_") else "none" if first else "RGGB"
    if m.image_timeoffset_s:
        det.notes.append(f"images: mission.yaml image.timeoffset {m.image_timeoffset_s} s is in time_offsets_s.images")
    det.time_offset_images = m.image_timeoffset_s
    from core.formats.load import list_image_files
    from core.formats.opencv_yaml import looks_like_stereo_yaml

    names = []
    for s in dict.fromkeys(sub):
        d = root / folder / s
        names += [(Path(s) / n).as_posix() if s != "." else n for n in list_image_files(d)]
    det.image_names, det.n_images = names, len(names)
    ymls = [p for p in files if p.is_file() and p.suffix.lower() in (".yaml", ".yml", ".xml")
            and p.name not in ("dive.yaml", "config.yaml", "mission.yaml", "vehicle.yaml") and looks_like_stereo_yaml(p)]
    if ymls:
        det.calibration_format, det.calibration_file = "opencv_yaml", _rel(ymls[0], root)
        det.notes.append(f"calibration: {det.calibration_file} (OpenCV/oplab stereo YAML)")
    else:
        det.notes.append("calibration: found no oplab/OpenCV stereo YAML, REVIEW")
    if origin is not None:
        det.origin, det.origin_source = origin, "--origin"
    else:
        det.origin, det.origin_source = (m.latitude_deg, m.longitude_deg), "mission.yaml origin"
    _oplab_vehicle(det, root, vehicle, m.cameras[0].name if m.cameras else "camera1")
    return True


def _oplab_vehicle(det, root: Path, vehicle, camera: str) -> None:
    """Lever arms from vehicle.yaml; the DVL's and INS's angles are zeroed: oplab took them out of the velocity and
    orientation records when it parsed nav_standard.json, and seafloor must not apply them twice."""
    from pipeline.inspect_dive import find_vehicle_yaml, read_vehicle_yaml

    vpath = Path(vehicle) if vehicle else find_vehicle_yaml(root)
    if vpath is None:
        det.notes.append("lever arms: no vehicle.yaml; defaults written, REVIEW")
        return
    try:
        det.vehicle = read_vehicle_yaml(vpath, camera=camera)
    except SeafloorError as e:
        if vehicle:
            raise
        det.notes.append(f"lever arms: {vpath} not used ({e}); defaults written, REVIEW")
        return
    for arm in ("body_T_dvl", "body_T_attitude"):
        a = det.vehicle.arms.get(arm)
        if a is not None and any(a[3:]):
            det.notes.append(f"lever arms: {arm} angles {a[3:]} zeroed: oplab applied them when it parsed "
                             "nav_standard.json")
            det.vehicle.arms[arm] = list(a[:3]) + [0.0, 0.0, 0.0]
    det.notes.append(f"lever arms: from {vpath}")
    det.notes += [f"lever arms: {n}" for n in det.vehicle.notes]


def detect_rosbag(det, files: list[Path], root: Path, origin) -> bool:
    """ROS 1 / ROS 2 bags: topics by message type, calibration from camera_info, lever arms from /tf_static, the
    origin from --origin, else an /origin (or *datum*) NavSatFix, else the first GPS fix, else the first USBL fix."""
    from core.formats.rosbag import bag_inventory, guess_topics, lever_arms_from_bag

    bags = find_bags(root, files)
    if not bags:
        return False
    inv = bag_inventory(bags)
    topics, notes = guess_topics(inv)
    det.nav_format = "rosbag"
    det.nav_files = [_rel(b, root) for b in bags]
    det.ros = topics
    det.notes.append(f"nav: {len(bags)} ROS bag(s) {', '.join(det.nav_files)}; {len(inv)} topics: "
                     + ", ".join(f"{t.topic} ({t.msgtype.rsplit('/', 1)[-1]}, {t.count})" for t in inv[:20]))
    for k in ROS_KEYS:
        if k in topics:
            det.notes.append(f"ros.{k}: {topics[k]}")
    det.notes += notes
    missing = [k for k in ("dvl", "depth", "attitude") if k not in topics]
    if missing:
        det.notes.append(f"ros: no topic for {', '.join(missing)} (REVIEW: name them in the ros section)")
    img_bag = _bag_with(bags, inv, topics.get("image_left"), root)
    if topics.get("image_left") and topics.get("image_right"):
        det.images_format, det.images_folder = "rosbag", img_bag
        det.notes.append(f"images: {topics['image_left']} and {topics['image_right']} in {img_bag}, streamed from "
                         "the bag")
        det.bayer, det.image_names = _bag_images(root, bags, topics)
        det.n_images = len(det.image_names)
    else:
        det.notes.append("images: no left/right image topics found")
    if topics.get("camera_info_left") and topics.get("camera_info_right"):
        det.calibration_format, det.calibration_file = "camera_info", _bag_with(
            bags, inv, topics["camera_info_left"], root)
        det.notes.append(f"calibration: {topics['camera_info_left']} and {topics['camera_info_right']} "
                         "(baseline from the right projection matrix)")
    else:
        det.notes.append("calibration: no camera_info topics; REVIEW calibration (an OpenCV YAML or .calib)")
    if origin is not None:
        det.origin, det.origin_source = origin, "--origin"
    else:
        det.origin, det.origin_source = _bag_origin(bags, inv, topics)
    from pipeline.inspect_dive import VehicleArms

    arms, tf_notes = lever_arms_from_bag(bags, {k: v for k, v in topics.items()
                                                if k in ("dvl", "depth", "attitude", "usbl", "image_left")})
    det.vehicle = VehicleArms(bags[0], arms, {a: "/tf_static" for a in arms}, [], kind="bag")
    det.notes += [f"lever arms: {n}" for n in tf_notes]
    return True


def _bag_with(bags: list[Path], inv, topic: str | None, root: Path) -> str:
    """The bag (relative) holding `topic`: the first bag when there is one, else the first that has it."""
    if len(bags) == 1 or not topic:
        return _rel(bags[0], root)
    from core.formats.rosbag import bag_inventory

    for b in bags:
        if any(t.topic == topic for t in bag_inventory([b], with_stamps=False)):
            return _rel(b, root)
    return _rel(bags[0], root)


def _bag_images(root: Path, bags: list[Path], topics: dict) -> tuple[str, list[str]]:
    """(bayer pattern from the left topic's encoding, a sample of image names to measure the levels on)."""
    from core.formats.rosbag import IMAGE_SUFFIX, messages, open_bags

    bayer, names = "none", []
    reader = open_bags(bags)
    try:
        for side in ("image_left", "image_right"):
            conns = [c for c in reader.connections if c.topic == topics[side]]
            stamps = []
            for c, t_ns, raw in messages(reader, connections=conns):
                stamps.append(t_ns)
                if side == "image_left" and len(stamps) == 1:
                    try:
                        enc = str(getattr(reader.deserialize(raw, c.msgtype), "encoding", ""))
                    except Exception:  # noqa: BLE001
                        enc = ""
                    if enc.startswith("bayer_"):
                        bayer = enc[6:10].upper()
            pick = np.unique(np.linspace(0, len(stamps) - 1, min(16, len(stamps))).round().astype(int)) \
                if stamps else []
            # names must have an L / R marker for measure_image_levels' halves: `left`/`right` in the topic do
            names += [f"{topics[side].lstrip('/')}/{stamps[i]}{IMAGE_SUFFIX}" for i in pick]
    finally:
        reader.close()
    return bayer, names


def _bag_origin(bags: list[Path], inv, topics: dict) -> tuple[tuple[float, float] | None, str]:
    from core.formats.rosbag import messages, open_bags

    fixes = [t.topic for t in inv if t.msgtype == "sensor_msgs/msg/NavSatFix"]
    order = [t for t in fixes if "origin" in t.lower() or "datum" in t.lower()]
    order += [t for t in (topics.get("gps"), topics.get("usbl")) if t in fixes and t not in order]
    reader = open_bags(bags)
    try:
        for topic in order:
            conns = [c for c in reader.connections if c.topic == topic]
            for c, _, raw in messages(reader, connections=conns):
                try:
                    m = reader.deserialize(raw, c.msgtype)
                except Exception:  # noqa: BLE001
                    continue
                if m.status.status >= 0 and -90 <= m.latitude <= 90 and -180 <= m.longitude <= 180:
                    guess = "" if ("origin" in topic.lower() or "datum" in topic.lower()) else " (REVIEW)"
                    return (float(m.latitude), float(m.longitude)), f"first fix of {topic}{guess}"
    finally:
        reader.close()
    return None, ""


# ------------------------------------------------------------------------------------------------------ check

def source_stats(root: Path, spec) -> list:
    """Per-topic (rosbag) or per-file (oplab) counts, rates and gaps, as pipeline.inspect_dive.StreamStats; the
    `extra` says what each is used as. Empty for other layouts."""
    from pipeline.inspect_dive import stream_stats

    out = []
    if spec.nav.format == "rosbag":
        from core.formats.load import bag_files
        from core.formats.rosbag import bag_inventory

        roles = {getattr(spec.ros, k): k for k in ROS_KEYS if getattr(spec.ros, k)}
        for t in bag_inventory(bag_files(root, spec)):
            role = roles.get(t.topic) or ("lever arms (init)" if t.topic == "/tf_static" else "origin (init)"
                                          if any(w in t.topic.lower() for w in ("origin", "datum")) else "not used")
            out.append(stream_stats(t.topic, t.stamps_s, f"{t.msgtype.rsplit('/', 1)[-1]}; {role}"))
    elif spec.nav.format == "oplab":
        from core.formats.oplab import iter_nav_standard, nav_standard_path
        from core.measurements import ReadReport

        js = nav_standard_path(root, spec)
        by: dict[str, list[float]] = {}
        rep = ReadReport()
        try:
            for _, rec in iter_nav_standard(js, rep):
                if isinstance(rec, dict):
                    try:
                        by.setdefault(str(rec.get("category")), []).append(float(rec["epoch_timestamp"]))
                    except (KeyError, TypeError, ValueError):
                        continue
        except SeafloorError:
            return out
        rel = js.relative_to(root).as_posix() if js.is_relative_to(root) else str(js)
        for cat, ts in sorted(by.items()):
            out.append(stream_stats(f"{rel}:{cat}", np.sort(ts), "nav_standard records"))
        folder = root / spec.images.folder
        from core.formats.acfr_images import is_acfr_image_name, parse_acfr_image_name

        for sub in sorted({p.parent for p in folder.rglob("*") if p.is_file()} if folder.is_dir() else []):
            names = [p.name for p in sub.iterdir() if p.is_file() and is_acfr_image_name(p.name)]
            for side in ("LC", "RC"):
                ts = sorted(parse_acfr_image_name(n)[0] for n in names if f"_{side}" in n)
                if ts:
                    out.append(stream_stats(f"{sub.relative_to(root).as_posix()}/*_{side}*", np.asarray(ts),
                                            "image files"))
    return out
