"""Named simulator presets: nested overrides of SimConfig's defaults (`seafloor simulate --preset NAME`).

tiny    ~42 pairs at 340x256: one small square loop (2.4 m sides) that overlaps itself for ~1 m, so loop closures
        can be tested; no descent (the dive starts and ends at altitude). For tests: seconds to generate.
demo    a 12 x 12 m grid, 4 lines each way, ~480 pairs at 680x512.
survey  a 40 x 40 m grid, 3 lines each way, ~1,230 pairs at 1360x1024 (benchmarks).
reef    an 8 x 8 m grid, 4 lines each way, at 3.5 m over bommies 1-2 m high with near-vertical walls (steep cells:
        texturing, LOD, ortho), ~300 pairs at 680x512.
habitats a 16 x 16 m grid, 4 lines each way, ~650 pairs at 340x256 over four habitat zones (sand, rubble, reef,
        rock) in comparable shares (terrain.habitat_layout: zones), for habitat classification.
mosaic  a 7 x 3.6 m lawnmower of 5 lines (no cross lines) at 680x512 over a near-flat plain (no mounds, 0.08 m
        undulation), ~150 pairs:
        camera-only mosaicking with the navigation withheld (tests/mosaic); 2.5 min to generate on a busy 2-core VM.
slope   a 7 x 7 m grid, 3 lines each way, ~200 pairs at 340x256, flown at one depth over a 15 deg slope with small
        mounds: the camera's altitude runs from 1.6 to 3.3 m (the colour model's range terms; benchmarks/bench_colour.py).
nav4h   a whole ~4 hour dive: surface (GPS), descent to 40 m, a 100 x 100 m grid of 32 lines each way, ascent,
        surface; ~26,000 image times, no images (navigation benchmarks).
dive4h  a whole dive with images: a 110 x 90 m grid of 32 lines each way (legs 2.9 and 3.6 m apart), ~26,700 pairs
        at 340x256 (the scale benchmark's whole dive; benchmarks/bench_process.py --sizes).
dive5k  the same line spacing over 50 x 40 m (15 lines each way): ~5,650 pairs (the scale benchmark's middle size).
dive1k  the same line spacing over 21.4 x 17.1 m (7 lines each way): ~1,180 pairs (its smallest size).
"""

from __future__ import annotations

from typing import Any

from core.dataclass_yaml import from_dict, merge, to_dict
from core.errors import ConfigError
from simulation.config import SimConfig

PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {
        "name": "tiny",
        "camera": {"width_px": 340, "height_px": 256},
        "survey": {"pattern": "square", "length_m": 2.4, "width_m": 2.4, "turn_radius_m": 1.0,
                   "loop_overrun_m": 0.8},
        "vehicle": {"descend": False, "lead_in_s": 1.0},
        "terrain": {"cell_m": 0.02, "margin_m": 2.5, "mound_height_m": [0.2, 0.45], "mound_radius_m": [0.6, 1.2],
                    "mounds_per_100m2": 3.0},
    },
    "demo": {
        "name": "demo",
        "camera": {"width_px": 680, "height_px": 512},
        "survey": {"pattern": "lawnmower", "length_m": 12.0, "width_m": 12.0, "lines": 4, "cross_lines": True},
        "terrain": {"cell_m": 0.03, "margin_m": 3.0},
        "vehicle": {"surface_time_s": 10.0},
    },
    "survey": {
        "name": "survey",
        "camera": {"width_px": 1360, "height_px": 1024},
        "survey": {"pattern": "lawnmower", "length_m": 40.0, "width_m": 40.0, "lines": 3, "cross_lines": True},
        "terrain": {"cell_m": 0.04, "margin_m": 3.0},
        "vehicle": {"surface_time_s": 10.0},
        "render": {"workers": 2},
    },
    "reef": {
        "name": "reef",
        "camera": {"width_px": 680, "height_px": 512},
        "survey": {"pattern": "lawnmower", "length_m": 8.0, "width_m": 8.0, "lines": 4, "cross_lines": True,
                   "altitude_m": 3.5},
        # Bommies 1-2 m high with near-vertical walls: at the usual 2 m the footprint is smaller than a bommie and
        # its walls and the floor at their feet get few views; 3.5 m sees a bommie whole
        "terrain": {"cell_m": 0.02, "margin_m": 3.0, "mound_profile": "reef", "mound_height_m": [1.0, 2.0],
                    "mound_radius_m": [0.8, 1.6], "mounds_per_100m2": 4.0, "min_mounds": 4, "mound_spacing_m": 0.8,
                    "mound_wall_m": 0.05},
        "vehicle": {"surface_time_s": 10.0},
        "render": {"workers": 2},
    },
    "habitats": {
        "name": "habitats",
        "camera": {"width_px": 340, "height_px": 256},
        # Lines 4 m apart through the zone centres (8 m zones centred 4 m in from the corner), so the legs cross a
        # zone border only every 8 m and most images see one class
        "survey": {"pattern": "lawnmower", "length_m": 16.0, "width_m": 16.0, "lines": 4, "cross_lines": True},
        "terrain": {"cell_m": 0.03, "margin_m": 3.0, "habitat_layout": "zones", "zone_size_m": 8.0,
                    "mounds_per_100m2": 0.0, "min_mounds": 0},
        "vehicle": {"surface_time_s": 10.0},
        "render": {"workers": 2},
    },
    "mosaic": {
        "name": "mosaic",
        "camera": {"width_px": 680, "height_px": 512},
        # 5 lines 0.9 m apart under a 1.6 m wide footprint (about 45 % side overlap), so neighbouring strips overlap
        # enough for cross-strip links; no mounds and a low undulation (0.08 m, the default 0.3 m), so the seafloor
        # is close to one plane as a 2-D mosaic assumes
        "survey": {"pattern": "lawnmower", "length_m": 7.0, "width_m": 3.6, "lines": 5, "cross_lines": False,
                   "turn_radius_m": 0.45},
        "terrain": {"cell_m": 0.02, "margin_m": 2.0, "mounds_per_100m2": 0.0, "min_mounds": 0,
                    "undulation_m": 0.08},
        "vehicle": {"descend": False, "lead_in_s": 1.0},
        "render": {"workers": 2},
    },
    "slope": {
        "name": "slope",
        "camera": {"width_px": 340, "height_px": 256},
        "survey": {"pattern": "lawnmower", "length_m": 7.0, "width_m": 7.0, "lines": 3, "cross_lines": True,
                   "altitude_m": 1.6},
        # the depth is held (a very slow altitude controller) over a steep slope, so the altitude varies by 1.7 m
        "vehicle": {"descend": False, "lead_in_s": 1.0, "altitude_tau_s": 10000.0},
        "terrain": {"cell_m": 0.02, "margin_m": 3.0, "slope_deg": 15.0, "mound_height_m": [0.2, 0.45],
                    "mound_radius_m": [0.6, 1.2], "mounds_per_100m2": 3.0},
    },
    "nav4h": {
        "name": "nav4h",
        "images": False,
        "survey": {"pattern": "lawnmower", "length_m": 100.0, "width_m": 100.0, "lines": 32, "cross_lines": True},
        "terrain": {"cell_m": 0.25, "margin_m": 6.0, "base_depth_m": 40.0},
        "vehicle": {"surface_time_s": 500.0},
        "noise": {"dvl_dropouts_per_hour": 2.0},
    },
    # The scale benchmark's dives (#17): the navigation, the survey geometry and the pair count of a real dive; the
    # images at a quarter of Sirius' size in each direction, so that rendering the whole dive takes under an hour on
    # 2 cores. Every stage still sees every pair, cell and tile of the real dive; only the pixels per pair shrink.
    # The three sizes share the line spacing (so the overlaps, the closures and the views per pair and per cell
    # are alike) and differ in extent only.
    **{name: {"name": name, "camera": {"width_px": 340, "height_px": 256},
              "survey": {"pattern": "lawnmower", "length_m": length, "width_m": width, "lines": lines,
                         "cross_lines": True},
              "terrain": {"cell_m": 0.04, "margin_m": 3.0}, "vehicle": {"surface_time_s": 10.0},
              "noise": {"dvl_dropouts_per_hour": 2.0}, "render": {"workers": 2}}
       for name, length, width, lines in [("dive4h", 110.0, 90.0, 32), ("dive5k", 50.0, 40.0, 15),
                                          ("dive1k", 21.4, 17.1, 7)]},
}


def preset_dict(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """`--set survey.length_m=20 --set noise.enabled=false` -> nested dict (core.dataclass_yaml.parse_set).

    A few shorthands name the most used keys without their section: area_m (length and width), lines, altitude_m,
    speed_mps, resolution (WxH); seed is not one (use --seed).
    """
    from core.dataclass_yaml import parse_set as parse

    return parse(items, _SHORTHANDS, example="key=value (e.g. survey.length_m=20)")


_SHORTHANDS = {
    "area_m": lambda v: {"survey.length_m": v, "survey.width_m": v},
    "lines": lambda v: {"survey.lines": v},
    "altitude_m": lambda v: {"survey.altitude_m": v},
    "speed_mps": lambda v: {"vehicle.speed_mps": v},
    "resolution": lambda v: {"camera.width_px": int(str(v).lower().split("x")[0]),
                             "camera.height_px": int(str(v).lower().split("x")[1])},
}


def make_config(preset: str | None = None, overrides: dict[str, Any] | None = None) -> SimConfig:
    """Code defaults < preset < overrides; unknown keys raise ConfigError with a 'did you mean'."""
    base = to_dict(SimConfig())
    data = merge(base, preset_dict(preset)) if preset else base
    data = merge(data, overrides or {})
    return from_dict(SimConfig, data)
