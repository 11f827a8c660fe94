"""The browser viewer driven in real headless Chromium (Debian's /usr/bin/chromium through playwright, WebGL on
SwiftShader): the page loads without console errors, the canvas shows the coloured model where the orthomosaic says
it is, zooming in fetches the finer tiles, a click gives the coordinates of a known point within 2 cm (and the images
whose footprints hold it), distances and areas measure what they should, and the view travels in the URL.

The fast test builds products whose surface is known exactly (an analytic relief, coloured by a pattern, as 3D Tiles
through core.formats.tiles3d and as GeoTIFF maps); the slow one processes the simulator's tiny dive and checks the
viewer against its products (the model's surface, the orthomosaic).
"""

from __future__ import annotations

import contextlib
import json
import threading
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1000, "height": 700}
ORIGIN = (-33.84, 151.26)


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} not installed (scripts/bootstrap.sh installs Debian's chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@contextlib.contextmanager
def served(products: Path):
    from pipeline.commands.view import make_server

    server = make_server(products, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@contextlib.contextmanager
def seafloor_view(dive: Path, products: Path):
    """`seafloor view DIVE --out PRODUCTS --no-browser --port 0` running; yields the page's address it prints."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-u", "-m", "pipeline.cli", "view", str(dive), "--out", str(products),
                             "--no-browser", "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if " at http://" in line:
                yield line.split(" at ", 1)[1].split()[0]
                break
        else:
            raise AssertionError(f"seafloor view exited with {proc.wait()}: {''.join(lines)}")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


class Viewer:
    """One page of the viewer, with what it logged and requested."""

    def __init__(self, browser, url: str) -> None:
        self.page = browser.new_page(viewport=VIEWPORT)
        self.console: list[tuple[str, str]] = []
        self.requests: list[str] = []
        self.page.on("console", lambda m: self.console.append((m.type, m.text)))
        self.page.on("pageerror", lambda e: self.console.append(("error", str(e))))
        self.page.on("requestfailed", lambda r: self.console.append(("error", f"request failed: {r.url}")))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(url)
        self.idle()

    def idle(self) -> None:
        self.page.evaluate("async () => { await window.seafloorViewer.ready; await window.seafloorViewer.idle(); }")

    def js(self, expr: str, arg=None):
        return self.page.evaluate(expr, arg)

    def errors(self) -> list[str]:
        return [text for kind, text in self.console if kind == "error"]

    def tiles_requested(self) -> set[str]:
        return {u.rsplit("/", 1)[1] for u in self.requests if u.endswith(".glb")}

    def set_view(self, position, target) -> None:
        self.js("([p, t]) => window.seafloorViewer.setView(p, t)", [list(position), list(target)])
        self.idle()

    def screen_of(self, ned) -> tuple[float, float]:
        s = self.js("([n, e, d]) => window.seafloorViewer.project(n, e, d)", list(map(float, ned)))
        return s["x"], s["y"]

    def canvas_rgb(self) -> np.ndarray:
        import cv2

        self.page.add_style_tag(content="#panel, #north, #scale { display: none !important; }")
        png = self.page.locator("#canvas").screenshot()
        self.page.add_style_tag(content="#panel, #north, #scale { display: block !important; }")
        return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


def _top_down(n: float, e: float, depth: float, height: float):
    """Camera `height` m above (n, e, depth), a hair to the south so that north is up; ENU position and target."""
    return [e, n - 1e-3 * height, -depth + height], [e, n, -depth]


def _footprint_holds(poly, n: float, e: float) -> bool:
    from matplotlib.path import Path as MplPath

    return len(poly) > 2 and bool(MplPath(np.asarray(poly)).contains_point((n, e)))


# --- the checks, on any products ----------------------------------------------------------------------------------

def _screen_of_many(v: Viewer, ned: np.ndarray) -> np.ndarray:
    """CSS pixel (x, y) of many local NED points through the viewer's camera matrices."""
    m = v.js("() => window.seafloorViewer.cameraMatrices()")
    view = np.asarray(m["view"]).reshape(4, 4).T
    proj = np.asarray(m["projection"]).reshape(4, 4).T
    world = np.column_stack([ned[:, 1], ned[:, 0], -ned[:, 2], np.ones(len(ned))])
    clip = world @ (proj @ view).T
    x, y = clip[:, 0] / clip[:, 3], clip[:, 1] / clip[:, 3]
    left, top, width, height = m["rect"]
    return np.column_stack([left + (x + 1) / 2 * width, top + (1 - y) / 2 * height])


def check_rendering_matches_orthomosaic(v: Viewer, products: Path, manifest: dict, cell_px: int = 4,
                                        mirror: bool = False) -> dict:
    """From straight above, the canvas shows the model where and as the orthomosaic layer has it.

    Each orthomosaic pixel, at the depth of the height field under it (the relief moves it on the screen), goes
    through the viewer's own camera onto the screen, into cells of `cell_px` pixels; over the cells that both the
    map and the canvas cover, the blurred brightness of the two correlates and their mean colours agree. Cells the
    map covers but the canvas leaves blank are counted. mirror: the map flipped east to west (a control: the check
    must fail on it)."""
    import cv2
    from scipy.interpolate import RegularGridInterpolator

    for t in manifest["tracks"]:
        v.js("(n) => window.seafloorViewer.setTrackVisible(n, false)", t["name"])
    v.js("() => window.seafloorViewer.homeView()")
    v.idle()
    shot = v.canvas_rgb().astype(np.float32)
    layer = next(x for x in manifest["layers"] if x["name"] == "orthomosaic")
    ortho = cv2.imread(str(products / "viewer" / layer["image"]), cv2.IMREAD_UNCHANGED)
    if mirror:
        ortho = np.ascontiguousarray(ortho[:, ::-1])
    h, w = ortho.shape[:2]
    n0, e0, n1, e1 = layer["bounds_ne"]
    rows, cols = np.nonzero(ortho[..., 3] == 255)
    north = n1 - (rows + 0.5) / h * (n1 - n0)
    east = e0 + (cols + 0.5) / w * (e1 - e0)
    s = manifest["surface"]
    sn0, se0, sn1, se1 = s["bounds_ne"]
    grid = np.array([s["fill_depth_m"] if d is None else d for d in s["depth_m"]]).reshape(s["rows"], s["cols"])
    depth = RegularGridInterpolator((np.linspace(sn1, sn0, s["rows"]), np.linspace(se0, se1, s["cols"])), grid,
                                    bounds_error=False, fill_value=s["fill_depth_m"])(np.column_stack([north, east]))
    xy = _screen_of_many(v, np.column_stack([north, east, depth]))
    H, W = shot.shape[0] // cell_px, shot.shape[1] // cell_px
    ci = np.floor(xy / cell_px).astype(int)
    ok = (ci[:, 0] >= 0) & (ci[:, 0] < W) & (ci[:, 1] >= 0) & (ci[:, 1] < H)
    flat = ci[ok, 1] * W + ci[ok, 0]
    count = np.bincount(flat, minlength=H * W).reshape(H, W)
    rgb_o = np.stack([np.bincount(flat, ortho[rows[ok], cols[ok], 2 - c].astype(float), minlength=H * W)
                      for c in range(3)], axis=-1).reshape(H, W, 3) / np.maximum(count, 1)[..., None]
    small = cv2.resize(shot, (W, H), interpolation=cv2.INTER_AREA)
    bg = cv2.resize(np.all(np.abs(shot - shot[2, 2]) < 3, axis=2).astype(np.float32), (W, H),
                    interpolation=cv2.INTER_AREA)
    # cells the map covers whole (its edge cells are partly empty)
    mapped = cv2.erode((count >= 0.5 * count[count > 0].mean()).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    blank = mapped & (bg > 0.5)
    both = mapped & (bg == 0)
    g_s = cv2.GaussianBlur(small.mean(axis=2), (0, 0), 1.0)[both]
    g_o = cv2.GaussianBlur(rgb_o.mean(axis=2).astype(np.float32), (0, 0), 1.0)[both]
    return {"n_cells": int(both.sum()), "blank_share": float(blank.sum() / max(1, mapped.sum())),
            "correlation": float(np.corrcoef(g_s, g_o)[0, 1]),
            "mean_colour_diff": np.abs(small[both].mean(axis=0) - rgb_o[both].mean(axis=0)).tolist(),
            "shot": shot.astype(np.uint8)}


def check_zoom_fetches_finer_tiles(v: Viewer, n: float, e: float, depth: float) -> tuple[set, set]:
    """Tiles fetched for the overview, then those fetched after zooming in with the mouse wheel over (n, e)."""
    before = v.tiles_requested()
    pos, tgt = _top_down(n, e, depth, 3.0)
    v.set_view(pos, tgt)
    x, y = v.screen_of((n, e, depth))
    v.page.mouse.move(x, y)
    for _ in range(8):
        v.page.mouse.wheel(0, -400)
        v.page.wait_for_timeout(60)
    v.idle()
    return before, v.tiles_requested() - before


def click_at(v: Viewer, ned) -> dict:
    """Click with the mouse where the point `ned` is on the screen; the viewer's readout of the point there."""
    x, y = v.screen_of(ned)
    v.page.mouse.click(x, y)
    got = v.js("() => window.seafloorViewer.lastPick")
    assert got is not None, f"a click at {x:.1f}, {y:.1f} picked nothing"
    return got


def check_pick_readout(got: dict, manifest: dict) -> None:
    """The readout's lat/lon and projected coordinates are the picked local point's (pyproj), its images those whose
    footprints hold it."""
    from pyproj import Transformer

    from core.geo import LocalFrame

    frame = LocalFrame(manifest["frame"]["origin_lat_deg"], manifest["frame"]["origin_lon_deg"])
    lat, lon = frame.to_lat_lon(got["north_m"], got["east_m"])
    # 1e-8 degrees is about a millimetre
    assert abs(got["lat_deg"] - lat) < 1e-8 and abs(got["lon_deg"] - lon) < 1e-8
    x, y = Transformer.from_crs(frame.proj4, f"EPSG:{manifest['frame']['crs_epsg']}", always_xy=True).transform(
        got["east_m"], got["north_m"])
    assert abs(got["projected"]["easting_m"] - x) < 1e-3 and abs(got["projected"]["northing_m"] - y) < 1e-3
    expected = {p["image"] for p in manifest["pairs"] if _footprint_holds(p["footprint_ne"], got["north_m"],
                                                                         got["east_m"])}
    assert {i["image"] for i in got["images"]} == expected


def check_measure(v: Viewer, points_ned: list) -> dict:
    v.js("() => window.seafloorViewer.setMode('distance')")
    for p in points_ned:
        x, y = v.screen_of(p)
        v.page.mouse.click(x, y)
    dist = v.js("() => window.seafloorViewer.measure()")
    v.js("() => window.seafloorViewer.setMode('area')")
    for p in points_ned:
        x, y = v.screen_of(p)
        v.page.mouse.click(x, y)
    area = v.js("() => window.seafloorViewer.measure()")
    v.js("() => window.seafloorViewer.setMode('pick')")
    return {"distance": dist, "area": area}


def check_view_in_url(browser, v: Viewer) -> None:
    """The address after a move holds the camera; a new page at that address opens at the same view."""
    cam = v.js("() => window.seafloorViewer.camera")
    url = v.page.url
    assert "camera=" in url and "target=" in url
    w = Viewer(browser, url)
    try:
        again = w.js("() => window.seafloorViewer.camera")
        assert np.allclose(again["position"], cam["position"], atol=2e-3)
        assert np.allclose(again["target"], cam["target"], atol=2e-3)
        assert not w.errors(), w.errors()
    finally:
        w.page.close()


# --- products whose surface is known exactly --------------------------------------------------------------------

N_RANGE, E_RANGE, DEPTH = (-1.0, 1.0), (-1.5, 1.5), 20.0
CELLS = {(n0, e0): f"cell_{'sn'[k]}{j}" for k, n0 in enumerate((-1.0, 0.0)) for j, e0 in enumerate((-1.5, -0.5, 0.5))}
"""South-west corner (north, east) of each cell of the known surface -> its name (s/n: south/north row, 0-2 west to
east)."""


def _depth(n, e):
    return DEPTH + 0.1 * np.sin(2 * np.pi * n / 1.5) * np.cos(2 * np.pi * e / 2.0)


def _colour(n, e):
    """A checker of 25 cm squares, shaded east to west, as uint8 RGB."""
    check = ((np.floor(n / 0.25) + np.floor(e / 0.25)) % 2).astype(float)
    shade = (e - E_RANGE[0]) / (E_RANGE[1] - E_RANGE[0])
    r = 40 + 170 * check
    g = 60 + 120 * shade
    b = 200 - 150 * check
    return np.stack([r, g, b], axis=-1).clip(0, 255).astype(np.uint8)


def _grid_mesh(n0, n1, e0, e1, step):
    ns = np.linspace(n0, n1, int(round((n1 - n0) / step)) + 1)
    es = np.linspace(e0, e1, int(round((e1 - e0) / step)) + 1)
    N, E = np.meshgrid(ns, es, indexing="ij")
    V = np.stack([N.ravel(), E.ravel(), _depth(N, E).ravel()], axis=1)
    r, c = len(ns), len(es)
    idx = np.arange(r * c).reshape(r, c)
    a, b, d, f = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, f], 1)])
    return V, F, _colour(V[:, 0], V[:, 1])


def _map_geotiff(path: Path, frame, fn, res: float, epsg: int = 32756, writer=None) -> None:
    """A GeoTIFF in UTM of fn(n, e) -> (h, w, C) over the surface's extent (no data outside)."""
    from pyproj import Transformer
    from rasterio.transform import from_origin

    from core.formats.geotiff import write_geotiff

    to_utm = Transformer.from_crs(frame.proj4, f"EPSG:{epsg}", always_xy=True)
    to_local = Transformer.from_crs(f"EPSG:{epsg}", frame.proj4, always_xy=True)
    ce, cn = np.meshgrid(E_RANGE, N_RANGE)
    x, y = to_utm.transform(ce.ravel(), cn.ravel())
    x0, y1 = np.floor(min(x) / res) * res, np.ceil(max(y) / res) * res
    w, h = int(np.ceil((max(x) - x0) / res)), int(np.ceil((y1 - min(y)) / res))
    X, Y = np.meshgrid(x0 + (np.arange(w) + 0.5) * res, y1 - (np.arange(h) + 0.5) * res)
    e, n = to_local.transform(X, Y)
    inside = (n >= N_RANGE[0]) & (n <= N_RANGE[1]) & (e >= E_RANGE[0]) & (e <= E_RANGE[1])
    (writer or write_geotiff)(path, fn(n, e, inside), epsg, from_origin(x0, y1, res, res))


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    """A products folder of an exactly known surface: two cells of two levels each, the orthomosaic and bathymetry
    of the same surface, two tracks, six image footprints; and its viewer."""
    from core.atomic import atomic_write_text
    from core.formats.tiles3d import bounding_box, glb_tile, tileset
    from core.geo import LocalFrame
    from viewer.build import ViewerInputs, write_viewer

    products = tmp_path_factory.mktemp("viewer") / "products"
    tiles = products / "meshing" / "tiles"
    tiles.mkdir(parents=True)
    frame = LocalFrame(*ORIGIN)
    cells = []
    # six cells of 1 m x 1 m, named by their south-west corner
    for (n0, e0), name in CELLS.items():
        levels = []
        for k, (step, err) in enumerate(((0.01, 0.0), (0.1, 0.005))):
            V, F, C = _grid_mesh(n0, n0 + 1.0, e0, e0 + 1.0, step)
            (tiles / f"{name}_L{k}.glb").write_bytes(glb_tile(V, F, C))
            levels.append({"uri": f"{name}_L{k}.glb", "geometric_error_m": err})
            box = bounding_box(V)
        cells.append({"box": box, "levels": levels})
    atomic_write_text(tiles / "tileset.json", json.dumps(tileset(cells, *ORIGIN)))
    (products / "meshing" / "model.crs.json").write_text(json.dumps({"crs": "EPSG:32756"}))
    ortho = products / "ortho"
    ortho.mkdir()
    _map_geotiff(ortho / "orthomosaic.tif", frame, lambda n, e, ok: np.concatenate(
        [np.moveaxis(_colour(n, e), -1, 0), (255 * ok)[None].astype(np.uint8)]), 0.005)
    _map_geotiff(ortho / "bathymetry.tif", frame, lambda n, e, ok: np.where(ok, _depth(n, e), np.nan)[None].astype(
        np.float32), 0.05)
    from core.formats.geotiff import write_class_geotiff

    def classes(n, e, ok):
        return np.where(ok, (n >= 0).astype(np.uint8), 255).astype(np.uint8)

    habitat = products / "habitat"
    habitat.mkdir()
    _map_geotiff(habitat / "class_map.tif", frame, classes, 0.05,
                 writer=lambda path, bands, epsg, t: write_class_geotiff(path, bands, epsg, t, ["sand", "reef"],
                                                                         [(230, 159, 0), (0, 114, 178)]))
    nav = products / "nav"
    nav.mkdir()
    t = np.linspace(0, 2 * np.pi, 50)
    for name, r in (("dead_reckoning", 0.9), ("slam", 0.8)):
        rows = [f"{1.7e9 + k:.6f} {r * np.sin(a):.6f} {1.3 * r * np.cos(a):.6f} {DEPTH - 2:.6f} 0 0 0 1"
                for k, a in enumerate(t)]
        (nav / f"{name}.tum").write_text("\n".join(rows) + "\n")
    pairs = []
    for k, (n, e) in enumerate([(-0.5, -1.0), (-0.5, 0.0), (-0.5, 1.0), (0.5, -1.0), (0.5, 0.0), (0.5, 1.0)]):
        fp = [[n - 0.6, e - 0.6], [n - 0.6, e + 0.6], [n + 0.6, e + 0.6], [n + 0.6, e - 0.6]]
        pairs.append({"stem": f"PR_{k:03d}", "stamp_s": 1.7e9 + k, "left_image": f"/raw/PR_{k:03d}_LC16.tif",
                      "world_T_cam": np.eye(4).tolist(), "footprint_ne": fp})
    (products / "meshing" / "pairs_index.json").write_text(json.dumps(pairs))
    inp = ViewerInputs(products=products, tileset=tiles / "tileset.json", frame=frame, name="known surface",
                       crs_json=products / "meshing" / "model.crs.json", orthomosaic=ortho / "orthomosaic.tif",
                       bathymetry=ortho / "bathymetry.tif", class_map=habitat / "class_map.tif", tracks={"dead_reckoning": nav / "dead_reckoning.tum",
                                                                    "slam": nav / "slam.tum"},
                       pairs_index=products / "meshing" / "pairs_index.json")
    res = write_viewer(inp, products / "viewer")
    assert res["layers"] == ["orthomosaic", "bathymetry", "class_map"] and res["n_pairs"] == 6
    return products


def test_the_layers_are_where_the_manifest_says(synthetic):
    """Each layer PNG, read at the local north/east of a point through the manifest's bounds, has that point's
    colour (the orthomosaic), depth colour order (the bathymetry) and class (the class map): the GeoTIFFs in UTM were
    reprojected onto the local frame, not just copied."""
    import cv2

    manifest = json.loads((synthetic / "viewer" / "manifest.json").read_text())
    layers = {x["name"]: x for x in manifest["layers"]}
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.9, 0.9, 400), rng.uniform(-1.4, 1.4, 400)])
    # away from the checker's edges (2 cm) and the class boundary, where a pixel mixes two colours
    frac = np.abs((pts / 0.25) - np.round(pts / 0.25)) * 0.25
    pts = pts[(frac.min(axis=1) > 0.02) & (np.abs(pts[:, 0]) > 0.1)]

    def sample(name, flags=cv2.IMREAD_UNCHANGED):
        layer = layers[name]
        img = cv2.imread(str(synthetic / "viewer" / layer["image"]), flags)
        n0, e0, n1, e1 = layer["bounds_ne"]
        h, w = img.shape[:2]
        r = ((n1 - pts[:, 0]) / (n1 - n0) * h).astype(int)
        c = ((pts[:, 1] - e0) / (e1 - e0) * w).astype(int)
        return img[r, c]

    ortho = sample("orthomosaic")
    assert np.all(ortho[:, 3] == 255)
    assert np.abs(ortho[:, [2, 1, 0]].astype(int) - _colour(pts[:, 0], pts[:, 1]).astype(int)).max() <= 3
    classes = sample("class_map")
    assert np.array_equal(classes[:, [2, 1, 0]], np.where((pts[:, 0] >= 0)[:, None], [0, 114, 178], [230, 159, 0]))
    assert [c["name"] for c in layers["class_map"]["legend"]["classes"]] == ["sand", "reef"]
    # the height field the layers are draped on is the bathymetry: within 1 cm of the surface at its vertices
    s = manifest["surface"]
    n0, e0, n1, e1 = s["bounds_ne"]
    N, E = np.meshgrid(np.linspace(n1, n0, s["rows"]), np.linspace(e0, e1, s["cols"]), indexing="ij")
    D = np.array([np.nan if v is None else v for v in s["depth_m"]]).reshape(N.shape)
    inner = (np.abs(N) < 0.9) & (np.abs(E) < 1.4)
    assert np.isfinite(D[inner]).all() and np.abs(D[inner] - _depth(N[inner], E[inner])).max() < 0.01


def test_a_viewer_of_a_model_alone_and_bad_inputs(synthetic, tmp_path):
    """Without maps, tracks or pairs the page still gets its model (and says what it left out); a pairs index that
    is not JSON is named with its line; a viewer outside the products folder, which a copy of it would lose, is
    refused."""
    from core.errors import StageError
    from core.geo import LocalFrame
    from viewer.build import ViewerInputs, write_viewer

    tileset = synthetic / "meshing" / "tiles" / "tileset.json"
    alone = synthetic / "model_alone"
    res = write_viewer(ViewerInputs(products=synthetic, tileset=tileset, frame=LocalFrame(*ORIGIN)), alone)
    manifest = json.loads((alone / "manifest.json").read_text())
    assert manifest["layers"] == [] and manifest["tracks"] == [] and manifest["surface"] is None
    assert set(res["left_out"]) == {"orthomosaic", "bathymetry", "class_map", "cluster_map", "pairs"}
    assert (alone / manifest["tileset"]).resolve() == tileset.resolve()
    bad = synthetic / "bad_pairs_index.json"
    bad.write_text('[{"stem": "a",\n "footprint_ne": [}]')
    with pytest.raises(StageError, match=r"bad_pairs_index.json: line 2"):
        write_viewer(ViewerInputs(products=synthetic, tileset=tileset, frame=LocalFrame(*ORIGIN), pairs_index=bad),
                     synthetic / "model_bad")
    with pytest.raises(StageError, match="outside the products folder"):
        write_viewer(ViewerInputs(products=synthetic, tileset=tileset, frame=LocalFrame(*ORIGIN)), tmp_path / "v")


def test_the_server_sends_the_3d_formats_with_their_types(synthetic):
    import urllib.request

    with served(synthetic) as base:
        for rel, mime in (("meshing/tiles/cell_s0_L1.glb", "model/gltf-binary"),
                          ("meshing/tiles/tileset.json", "application/json"),
                          ("ortho/orthomosaic.tif", "image/tiff"), ("viewer/viewer.js", "text/javascript"),
                          ("viewer/index.html", "text/html")):
            with urllib.request.urlopen(f"{base}/{rel}") as r:
                assert r.headers["Content-Type"].split(";")[0] == mime, rel
                assert r.read() == (synthetic / rel).read_bytes()


def test_the_viewer_shows_and_measures_a_known_surface(browser, synthetic):
    manifest = json.loads((synthetic / "viewer" / "manifest.json").read_text())
    with served(synthetic) as base:
        v = Viewer(browser, f"{base}/viewer/index.html")
        try:
            assert not v.errors(), v.errors()
            # the overview needs only the coarse level
            assert v.tiles_requested() == {f"{c}_L1.glb" for c in CELLS.values()}

            r = check_rendering_matches_orthomosaic(v, synthetic, manifest)
            print("viewer, known surface:", {k: r[k] for k in r if k != "shot"})
            assert r["n_cells"] > 8000, r["n_cells"]
            assert r["blank_share"] < 0.02, f"{r['blank_share']:.1%} of the model's area is blank on the canvas"
            assert r["correlation"] > 0.8, r["correlation"]
            assert max(r["mean_colour_diff"]) < 12, r["mean_colour_diff"]

            before, after = check_zoom_fetches_finer_tiles(v, 0.3, -0.6, float(_depth(0.3, -0.6)))
            print(f"viewer, known surface: tiles fetched for the overview {sorted(before)}, on zooming in {sorted(after)}")
            assert "cell_n0_L0.glb" in after and "cell_n0_L0.glb" not in before, (before, after)

            # paged by distance: from low in the west looking east, the near cells at the fine level, the far at
            # the coarse one
            v.set_view([-2.3, 0.0, -DEPTH + 0.35], [1.0, 0.0, -DEPTH])
            shown = v.js("() => window.seafloorViewer.visibleTiles()")
            print(f"viewer, known surface: tiles shown from low in the west: {sorted(shown)}")
            assert {"cell_s0_L0.glb", "cell_n0_L0.glb"} <= set(shown), shown
            assert {"cell_s2_L1.glb", "cell_n2_L1.glb"} <= set(shown), shown

            # the comparison with the orthomosaic can fail: against the map mirrored east to west it does
            v.js("() => window.seafloorViewer.homeView()")
            mirrored = check_rendering_matches_orthomosaic(v, synthetic, manifest, mirror=True)
            print(f"viewer, known surface: against the mirrored orthomosaic: correlation {mirrored['correlation']:.3f}")
            assert mirrored["correlation"] < 0.5, mirrored["correlation"]

            # a click on a known point of the surface, from 1.5 m above it
            n, e = 0.37, -0.51
            d = float(_depth(n, e))
            pos, tgt = _top_down(n, e, d, 1.5)
            v.set_view(pos, tgt)
            got = click_at(v, (n, e, d))
            err = np.linalg.norm([got["north_m"] - n, got["east_m"] - e, got["depth_m"] - d])
            print(f"viewer, known surface: a click {err * 1000:.3f} mm off the known point")
            assert err < 0.02, f"picked {got} for ({n}, {e}, {d}): {err * 100:.1f} cm off"
            check_pick_readout(got, manifest)
            assert {i["image"] for i in got["images"]} == {"PR_003_LC16.tif", "PR_004_LC16.tif"}

            # a 0.5 m x 0.4 m rectangle on the surface
            v.set_view(*_top_down(0.0, -0.5, DEPTH, 2.5))
            corners = [(0.0, -0.8), (0.0, -0.3), (0.4, -0.3), (0.4, -0.8)]
            m = check_measure(v, [(n, e, float(_depth(n, e))) for n, e in corners])
            truth = sum(np.linalg.norm(np.subtract((*corners[k], _depth(*corners[k])),
                                                   (*corners[k - 1], _depth(*corners[k - 1])))) for k in (1, 2, 3))
            print(f"viewer, known surface: distance {m['distance']['length_m']:.4f} m (true {truth:.4f} m), area "
                  f"{m['area']['area_m2']:.4f} m2 (true 0.2000 m2)")
            assert abs(m["distance"]["length_m"] - truth) < 0.02, (m["distance"], truth)
            assert abs(m["area"]["area_m2"] - 0.2) < 0.01, m["area"]

            check_view_in_url(browser, v)
            assert not v.errors(), v.errors()
        finally:
            v.page.close()


# --- the tiny dive, processed ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def processed_tiny(tiny_dive, tmp_path_factory) -> Path:
    from pipeline.cli import main

    out = tmp_path_factory.mktemp("viewer_tiny") / "products"
    assert main(["-q", "process", str(tiny_dive), "--out", str(out), "--workers", "2"]) == 0
    return out


def _surface_depth(ply: Path):
    """Depth of a mesh (PLY, local NED) under (north, east), by a vertical ray."""
    import open3d as o3d

    from core.formats.ply import read_ply

    V, F, _ = read_ply(ply)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))

    def depth(n: float, e: float) -> float:
        ray = o3d.core.Tensor([[n, e, float(V[:, 2].min()) - 10, 0, 0, 1]], dtype=o3d.core.Dtype.Float32)
        t = float(scene.cast_rays(ray)["t_hit"].numpy()[0])
        return float(V[:, 2].min()) - 10 + t

    return depth


@pytest.mark.slow
def test_the_viewer_of_the_tiny_dive(browser, tiny_dive, processed_tiny, tmp_path):
    import cv2

    products = processed_tiny
    manifest = json.loads((products / "viewer" / "manifest.json").read_text())
    assert manifest["tileset"] == "../meshing/tiles/tileset.json"
    # The known points are the model's (meshing/model.ply, the full-resolution mesh that the finest tiles hold):
    # the viewer must show them where they are. The model's own error against the truth is evaluate's to measure.
    model_depth = _surface_depth(products / "meshing" / "model.ply")
    # `seafloor view` writes the page again when it is missing, and serves it
    (products / "viewer" / "index.html").unlink()
    with seafloor_view(tiny_dive, products) as url:
        assert (products / "viewer" / "index.html").exists()
        v = Viewer(browser, url)
        try:
            assert not v.errors(), v.errors()
            overview = v.tiles_requested()
            assert overview and not any(u.endswith("_L0.glb") for u in overview), overview

            r = check_rendering_matches_orthomosaic(v, products, manifest)
            print("viewer, tiny dive:", {k: r[k] for k in r if k != "shot"})
            cv2.imwrite(str(tmp_path / "overview.png"), r["shot"][..., ::-1])
            assert r["blank_share"] < 0.05, f"{r['blank_share']:.1%} of the mapped area is blank on the canvas"
            assert r["correlation"] > 0.5, r["correlation"]
            assert max(r["mean_colour_diff"]) < 15, r["mean_colour_diff"]

            # known points: the model's surface under the middle of pairs' footprints
            centres = [np.asarray(p["footprint_ne"]).mean(axis=0) for p in manifest["pairs"][::7]]
            n, e = centres[0]
            d = model_depth(n, e)
            before, after = check_zoom_fetches_finer_tiles(v, n, e, d)
            print(f"viewer, tiny dive: tiles fetched for the overview {sorted(before)}, on zooming in {sorted(after)}")
            assert any(u.endswith("_L0.glb") for u in after), (before, after)

            errors = []
            for n, e in centres:
                d = model_depth(n, e)
                v.set_view(*_top_down(n, e, d, 1.5))
                got = click_at(v, (n, e, d))
                errors.append(np.linalg.norm([got["north_m"] - n, got["east_m"] - e, got["depth_m"] - d]))
                check_pick_readout(got, manifest)
                assert got["images"], f"no image saw the middle of a pair's footprint ({n:.3f}, {e:.3f})"
            print(f"viewer, tiny dive: clicks on {len(errors)} known points of the model: median "
                  f"{np.median(errors) * 1000:.2f} mm, max {max(errors) * 1000:.2f} mm off")
            assert max(errors) < 0.02, [f"{x * 100:.1f} cm" for x in errors]

            check_view_in_url(browser, v)
            assert not v.errors(), v.errors()
        finally:
            v.page.close()
