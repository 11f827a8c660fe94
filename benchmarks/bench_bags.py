"""Reading speed of ROS bag dives (core.formats.rosbag) for a bag of the demo dive's size. Prints figures; asserts
nothing.

The demo preset's navigation (simulated, no rendering) with one synthetic 680x512 16-bit image per camera and pair
time (the demo's size; the pixels do not matter to a reader), written with simulation.writers_ros as ROS 2 MCAP,
ROS 2 sqlite3 and ROS 1. Then, per bag: the topic inventory (check: every message's log time, no decoding), the
navigation reader (every navigation message decoded, image headers decoded for the pairing) and the image source
(every left and right image decoded from the bag, as the stereo stage reads them).

    nice .venv/bin/python benchmarks/bench_bags.py [--preset demo] [--storage mcap sqlite3 rosbag1]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--storage", nargs="+", default=["mcap", "sqlite3", "rosbag1"])
    a = ap.parse_args()
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_nav
    from core.formats.rosbag import bag_inventory, read_rosbag_nav
    from core.image_source import read_bag_image
    from pipeline.inspect_dive import init_dive
    from simulation.dive_writer import write_dive
    from simulation.writers_ros import write_rosbag_dive

    with tempfile.TemporaryDirectory(dir="/tmp") as d:
        d = Path(d)
        src = write_dive(d / "acfr", a.preset, 0, images=False, progress=False)
        spec = load_dive_spec(src / "dive.yaml")
        w, h = 680, 512
        from simulation.presets import PRESETS

        cam = PRESETS.get(a.preset, {}).get("camera", {})
        w, h = cam.get("width_px", w), cam.get("height_px", h)
        rng = np.random.default_rng(0)
        pixels = {True: (rng.integers(0, 4096, (h, w)) << 4).astype(np.uint16)}

        def synthetic(path):
            return pixels[True]

        nav = load_nav(src, spec)
        print(f"{a.preset}: {len(nav.images)} pairs at {w}x{h}, {len(nav.dvl.stamp_s)} DVL, "
              f"{len(nav.attitude.stamp_s)} attitude, {len(nav.depth.stamp_s)} depth, "
              f"{0 if nav.usbl is None else len(nav.usbl.stamp_s)} USBL")
        for storage in a.storage:
            out = d / storage
            t0 = time.perf_counter()
            bag = write_rosbag_dive(src, out, storage, read_image=synthetic)
            t_write = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in ([bag] if bag.is_file() else bag.iterdir()))
            init_dive(out, origin=(spec.origin.latitude_deg, spec.origin.longitude_deg))
            bspec = load_dive_spec(out / "dive.yaml")
            t0 = time.perf_counter()
            inv = bag_inventory([bag])
            t_inv = time.perf_counter() - t0
            n_msgs = sum(t.count for t in inv)
            t0 = time.perf_counter()
            bnav, _ = read_rosbag_nav([bag], bspec)
            t_nav = time.perf_counter() - t0
            n_nav = sum(t.count for t in inv if t.topic in {bspec.ros.dvl, bspec.ros.altitude, bspec.ros.depth,
                                                            bspec.ros.attitude, bspec.ros.usbl,
                                                            bspec.ros.image_left, bspec.ros.image_right})
            names = [*bnav.images.left, *bnav.images.right]
            t0 = time.perf_counter()
            nbytes = 0
            for n in names:
                nbytes += read_bag_image(out / bspec.images.folder / n).nbytes
            t_img = time.perf_counter() - t0
            print(f"{storage:8s} {n_msgs} messages, {size / 1e6:.0f} MB: write {t_write:.1f} s "
                  f"({n_msgs / t_write:.0f} msg/s); inventory {t_inv:.2f} s ({n_msgs / t_inv:.0f} msg/s); "
                  f"navigation + pairing {t_nav:.2f} s ({n_nav / t_nav:.0f} msg/s over {n_nav} messages); "
                  f"images {len(names)} in {t_img:.1f} s ({len(names) / t_img:.0f} images/s, "
                  f"{nbytes / 1e6 / t_img:.0f} MB/s)")
            shutil.rmtree(out)


if __name__ == "__main__":
    main()
