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

def check_rendering_matches_orthomosaic(v: Viewer, products: Path, manifest: dict) -> dict:
    """From straight above, the canvas shows the model where and as the orthomosaic layer has it: the orthomosaic
    warped into the screen through the viewer's own projection of the layer's corners correlates with the
    screenshot, and their mean colours agree."""
    import cv2

    for t in manifest["tracks"]:
        v.js("(n) => window.seafloorViewer.setTrackVisible(n, false)", t["name"])
    v.js("() => window.seafloorViewer.homeView()")
    v.idle()
    shot = v.canvas_rgb().astype(np.float32)
    layer = next(x for x in manifest["layers"] if x["name"] == "orthomosaic")
    ortho = cv2.imread(str(products / "viewer" / layer["image"]), cv2.IMREAD_UNCHANGED)
    h, w = ortho.shape[:2]
    n0, e0, n1, e1 = layer["bounds_ne"]
    d = manifest["depth_m"]
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([v.screen_of((n1, e0, d)), v.screen_of((n1, e1, d)), v.screen_of((n0, e1, d)),
                      v.screen_of((n0, e0, d))])
    H = cv2.getPerspectiveTransform(src, dst)
    size = (shot.shape[1], shot.shape[0])
    warped = cv2.warpPerspective(ortho, H, size, flags=cv2.INTER_AREA).astype(np.float32)
    rgb_o, alpha = warped[..., [2, 1, 0]], warped[..., 3]
    background = np.all(np.abs(shot - shot[2, 2]) < 3, axis=2)
    both = (alpha > 250) & ~background
    both = cv2.erode(both.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    blank_share = float(background[alpha > 250].mean())
    g_s = cv2.GaussianBlur(shot.mean(axis=2), (0, 0), 3)[both]
    g_o = cv2.GaussianBlur(rgb_o.mean(axis=2), (0, 0), 3)[both]
    corr = float(np.corrcoef(g_s, g_o)[0, 1])
    mean_diff = np.abs(shot[both].mean(axis=0) - rgb_o[both].mean(axis=0))
    return {"n_px": int(both.sum()), "blank_share": blank_share, "correlation": corr,
            "mean_colour_diff": mean_diff.tolist(), "shot": shot.astype(np.uint8)}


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


def _map_geotiff(path: Path, frame, fn, res: float, epsg: int = 32756) -> None:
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
    bands = fn(n, e, inside)
    write_geotiff(path, bands, epsg, from_origin(x0, y1, res, res))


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
    for name, (e0, e1) in (("west", (E_RANGE[0], 0.0)), ("east", (0.0, E_RANGE[1]))):
        levels = []
        for k, (step, err) in enumerate(((0.01, 0.0), (0.1, 0.005))):
            V, F, C = _grid_mesh(*N_RANGE, e0, e1, step)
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
                       bathymetry=ortho / "bathymetry.tif", tracks={"dead_reckoning": nav / "dead_reckoning.tum",
                                                                    "slam": nav / "slam.tum"},
                       pairs_index=products / "meshing" / "pairs_index.json")
    res = write_viewer(inp, products / "viewer")
    assert res["layers"] == ["orthomosaic", "bathymetry"] and res["n_pairs"] == 6
    return products


def test_the_viewer_shows_and_measures_a_known_surface(browser, synthetic):
    manifest = json.loads((synthetic / "viewer" / "manifest.json").read_text())
    with served(synthetic) as base:
        v = Viewer(browser, f"{base}/viewer/index.html")
        try:
            assert not v.errors(), v.errors()
            # the overview needs only the coarse level
            assert v.tiles_requested() == {"west_L1.glb", "east_L1.glb"}

            r = check_rendering_matches_orthomosaic(v, synthetic, manifest)
            print("viewer, known surface:", {k: r[k] for k in r if k != "shot"})
            assert r["n_px"] > 100_000, r["n_px"]
            assert r["blank_share"] < 0.02, f"{r['blank_share']:.1%} of the model's area is blank on the canvas"
            assert r["correlation"] > 0.8, r["correlation"]
            assert max(r["mean_colour_diff"]) < 12, r["mean_colour_diff"]

            before, after = check_zoom_fetches_finer_tiles(v, 0.3, -0.6, float(_depth(0.3, -0.6)))
            assert "west_L0.glb" in after and "west_L0.glb" not in before, (before, after)

            # a click on a known point of the surface, from 1.5 m above it
            n, e = 0.37, -0.51
            d = float(_depth(n, e))
            pos, tgt = _top_down(n, e, d, 1.5)
            v.set_view(pos, tgt)
            got = click_at(v, (n, e, d))
            err = np.linalg.norm([got["north_m"] - n, got["east_m"] - e, got["depth_m"] - d])
            print(f"viewer, known surface: a click {err * 100:.2f} cm off the known point")
            assert err < 0.02, f"picked {got} for ({n}, {e}, {d}): {err * 100:.1f} cm off"
            check_pick_readout(got, manifest)
            assert {i["image"] for i in got["images"]} == {"PR_003_LC16.tif", "PR_004_LC16.tif"}

            # a 0.5 m x 0.4 m rectangle on the surface
            v.set_view(*_top_down(0.0, -0.5, DEPTH, 2.5))
            corners = [(0.0, -0.8), (0.0, -0.3), (0.4, -0.3), (0.4, -0.8)]
            m = check_measure(v, [(n, e, float(_depth(n, e))) for n, e in corners])
            truth = sum(np.linalg.norm(np.subtract((*corners[k], _depth(*corners[k])),
                                                   (*corners[k - 1], _depth(*corners[k - 1])))) for k in (1, 2, 3))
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
    with served(products) as base:
        v = Viewer(browser, f"{base}/viewer/index.html")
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
            assert any(u.endswith("_L0.glb") for u in after), (before, after)

            errors = []
            for n, e in centres:
                d = model_depth(n, e)
                v.set_view(*_top_down(n, e, d, 1.5))
                got = click_at(v, (n, e, d))
                errors.append(np.linalg.norm([got["north_m"] - n, got["east_m"] - e, got["depth_m"] - d]))
                check_pick_readout(got, manifest)
                assert got["images"], f"no image saw the middle of a pair's footprint ({n:.3f}, {e:.3f})"
            print(f"viewer: clicks on {len(errors)} known points of the model: max {max(errors) * 100:.2f} cm off")
            assert max(errors) < 0.02, [f"{x * 100:.1f} cm" for x in errors]

            check_view_in_url(browser, v)
            assert not v.errors(), v.errors()
        finally:
            v.page.close()
