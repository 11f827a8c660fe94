"""evaluate's colour figures on rasters of known error: an orthomosaic that is the true albedo up to a gain and an
offset scores zero; a strip-wise lighting error raises the RMSE and shows as a seam step between strips, above the
step within a strip; the model's vertex colours are scored the same way."""

import numpy as np
import pytest

from core.geo import LocalFrame

FRAME = LocalFrame(-33.8, 151.3)
RES = 0.005  # m per pixel
SIZE = 800  # px: a 4 m square


def _albedo() -> np.ndarray:
    import cv2

    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur(rng.random((SIZE, SIZE)).astype(np.float32), (0, 0), 6)
    a = (a - a.mean()) / a.std()
    return np.stack([np.clip(120 + 30 * a * k, 5, 250) for k in (0.8, 1.0, 1.2)]).astype(np.float32)


def _write(path, bands: np.ndarray, alpha: bool) -> None:
    from rasterio.transform import from_origin

    from core.formats.geotiff import write_geotiff

    data = np.clip(bands, 0, 255).round().astype(np.uint8)
    if alpha:
        data = np.concatenate([data, np.full((1, SIZE, SIZE), 255, np.uint8)])
    # the local frame's own projection: north up, the square's corner 2 m north-west of the origin
    write_geotiff(path, data, FRAME.proj4, from_origin(-2.0, 2.0, RES, RES))


def _cameras() -> np.ndarray:
    """Camera north/east of a lawnmower over the square: 4 strips 1 m apart running north, 40 images each."""
    ne = []
    for k, east in enumerate(np.arange(-1.5, 2.0, 1.0)):
        north = np.linspace(-1.9, 1.9, 40)
        ne += [(n, east) for n in (north if k % 2 == 0 else north[::-1])]
    return np.array(ne)


@pytest.fixture(scope="module")
def rasters(tmp_path_factory):
    d = tmp_path_factory.mktemp("colour")
    albedo = _albedo()
    _write(d / "truth.tif", albedo, alpha=False)
    _write(d / "good.tif", 0.7 * albedo + 25, alpha=True)
    # each strip's lighting a little off, as an imperfect colour model leaves it: steps at the strip borders
    east = -2.0 + (np.arange(SIZE) + 0.5) * RES
    strip_gain = np.array([0.85, 1.1, 0.9, 1.15])[np.clip(((east + 2.0) // 1.0).astype(int), 0, 3)]
    _write(d / "strips.tif", albedo * strip_gain[None, None, :], alpha=True)
    return d, albedo


def test_a_map_true_up_to_gain_and_offset_scores_zero(rasters):
    from pipeline.evaluate import ortho_colour_error

    d, _ = rasters
    good = ortho_colour_error(d / "good.tif", d / "truth.tif", FRAME, _cameras())
    for c in ("red", "green", "blue"):
        assert good[f"ortho colour RMSE, {c} (albedo x 255)"] < 1.0  # 8-bit rounding and the blocks only
        assert good[f"ortho colour RMSE, {c}, gain only (albedo x 255)"] > 3.0  # the offset is an error there
    assert good["seam step between strips (albedo x 255)"] < 0.5


def test_strip_lighting_errors_show_as_rmse_and_seams(rasters):
    from pipeline.evaluate import ortho_colour_error

    d, albedo = rasters
    bad = ortho_colour_error(d / "strips.tif", d / "truth.tif", FRAME, _cameras())
    assert bad["ortho colour RMSE, green (albedo x 255)"] > 8.0
    assert bad["seam step between strips (albedo x 255)"] > 3 * bad["colour step within a strip (albedo x 255)"]
    assert bad["seam block pairs compared"] > 100 and bad["ortho colour blocks compared"] > 5000


def test_model_vertex_colours_against_the_albedo(rasters):
    from pipeline.evaluate import model_colour_error

    d, albedo = rasters
    rng = np.random.default_rng(1)
    ne = rng.uniform(-1.9, 1.9, (200_000, 2))
    # pixel (row, col) of each vertex in the truth raster (north up from 2 m, east from -2 m)
    r = ((2.0 - ne[:, 0]) / RES).astype(int)
    c = ((ne[:, 1] + 2.0) / RES).astype(int)
    true = albedo[:, r, c].T
    v = np.column_stack([ne, np.full(len(ne), 30.0)])
    good = model_colour_error(v, np.clip(0.8 * true + 5, 0, 255).astype(np.uint8), d / "truth.tif", FRAME)
    off = model_colour_error(v, np.clip(true * (1 + 0.3 * (ne[:, 1:] > 0)), 0, 255).astype(np.uint8),
                             d / "truth.tif", FRAME)
    assert good["model colour RMSE, mean of channels (albedo x 255)"] < 2.0
    assert off["model colour RMSE, mean of channels (albedo x 255)"] > 8.0


def test_model_colour_blocks_join_across_parts(rasters):
    """The model's colour figures from block sums of its parts (evaluate takes them cell by cell) are those of
    the whole, blocks that straddle two parts included."""
    from pipeline.evaluate import model_colour_blocks, model_colour_error, model_colour_figures

    d, albedo = rasters
    rng = np.random.default_rng(2)
    ne = rng.uniform(-1.9, 1.9, (100_000, 2))
    r = ((2.0 - ne[:, 0]) / RES).astype(int)
    c = ((ne[:, 1] + 2.0) / RES).astype(int)
    col = np.clip(albedo[:, r, c].T * (1 + 0.2 * (ne[:, :1] > 0.3)) + rng.normal(0, 3, (len(ne), 3)), 0, 255)
    col = col.astype(np.uint8)
    v = np.column_stack([ne, np.full(len(ne), 30.0)])
    whole = model_colour_error(v, col, d / "truth.tif", FRAME)
    # cut off the 4 cm block grid, so that blocks straddle the parts
    cut = (ne[:, 0] > 0.013) * 1 + (ne[:, 1] > -0.51) * 2
    parts = [model_colour_blocks(v[cut == k], col[cut == k], d / "truth.tif", FRAME) for k in range(4)]
    joined = model_colour_figures(parts + [None])
    assert joined.keys() == whole.keys()
    for k in whole:
        assert joined[k] == pytest.approx(whole[k], rel=1e-9, abs=1e-9), k
    assert whole["model colour RMSE, mean of channels (albedo x 255)"] > 3.0
