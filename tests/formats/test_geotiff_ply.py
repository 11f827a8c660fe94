"""core.formats.geotiff and core.formats.ply: round trips, the assembly -> COG path, unreadable files."""

import numpy as np
import pytest

from core.errors import SensorDataError


def test_write_geotiff_round_trips_bands_georeference_and_tags(tmp_path):
    from rasterio.transform import from_origin

    from core.formats.geotiff import pixel_centres, read_geotiff, write_geotiff
    from core.geo import LocalFrame

    frame = LocalFrame(-33.84, 151.26)
    tf = from_origin(-5.0, 12.0, 0.5, 0.5)
    depth = np.arange(6 * 4, dtype=np.float32).reshape(6, 4)
    write_geotiff(tmp_path / "d.tif", depth, frame.proj4, tf, tags={"units": "m"})
    r = read_geotiff(tmp_path / "d.tif")
    assert r.bands.shape == (1, 6, 4) and r.bands.dtype == np.float32
    np.testing.assert_array_equal(r.bands[0], depth)
    assert r.tags["units"] == "m" and r.nodata is None
    x, y = pixel_centres(r.transform, np.array([0, 5]), np.array([0, 3]))
    np.testing.assert_allclose(x, [-4.75, -3.25])
    np.testing.assert_allclose(y, [11.75, 9.25])
    rgb = np.zeros((3, 5, 7), np.uint8)
    rgb[1] = 200
    write_geotiff(tmp_path / "c.tif", rgb, 32756, tf, photometric="RGB")
    c = read_geotiff(tmp_path / "c.tif")
    assert c.crs.to_epsg() == 32756
    np.testing.assert_array_equal(c.bands, rgb)
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, no temporaries left


def test_assembly_windows_copy_into_a_cog_with_descriptions(tmp_path):
    from rasterio.transform import from_origin

    from core.formats.geotiff import assembly_geotiff, copy_to_cog, open_geotiff, read_geotiff, write_window

    rng = np.random.default_rng(0)
    full = rng.normal(size=(2, 300, 500)).astype(np.float32)
    with assembly_geotiff(tmp_path / "a.tif", width=500, height=300, count=2, dtype="float32", epsg=32756,
                          transform=from_origin(334000.0, 6250000.0, 0.02, 0.02), nodata=np.nan,
                          descriptions=["depth_m", "count"]) as ds:
        for r0 in range(0, 300, 256):
            for c0 in range(0, 500, 256):
                write_window(ds, full[:, r0:r0 + 256, c0:c0 + 256], c0, r0)
    copy_to_cog(tmp_path / "a.tif", tmp_path / "cog.tif")
    r = read_geotiff(tmp_path / "cog.tif")
    np.testing.assert_array_equal(r.bands, full)
    assert r.descriptions == ["depth_m", "count"] and np.isnan(r.nodata)
    with open_geotiff(tmp_path / "cog.tif") as src:
        assert src.profile["tiled"] and src.profile["compress"].lower() == "deflate"
    (tmp_path / "bad.tif").write_bytes(b"not a tiff")
    with pytest.raises(SensorDataError, match="bad.tif: not a readable GeoTIFF"):
        read_geotiff(tmp_path / "bad.tif")


def test_window_and_resampled_reads_of_an_open_geotiff(tmp_path):
    from rasterio.transform import from_origin

    from core.formats.geotiff import open_geotiff, pixel_centres, read_resampled, window, write_geotiff

    bands = np.arange(3 * 8 * 12, dtype=np.float32).reshape(3, 8, 12)
    write_geotiff(tmp_path / "m.tif", bands, 32756, from_origin(100.0, 200.0, 0.5, 0.5))
    with open_geotiff(tmp_path / "m.tif") as ds:
        win = window(4, 2, 6, 3)
        np.testing.assert_array_equal(ds.read([1, 2], window=win), bands[:2, 2:5, 4:10])
        x, y = pixel_centres(ds.window_transform(win), np.array([0]), np.array([0]))
        np.testing.assert_allclose([x[0], y[0]], [100.0 + 4 * 0.5 + 0.25, 200.0 - 2 * 0.5 - 0.25])
        mean = read_resampled(ds, [1, 3], (4, 6), "average")
        nearest = read_resampled(ds, 2, (4, 6), "nearest")
    assert mean.shape == (2, 4, 6) and nearest.shape == (4, 6)
    np.testing.assert_allclose(mean, bands[[0, 2]].reshape(2, 4, 2, 6, 2).mean(axis=(2, 4)))
    assert set(np.unique(nearest)) <= set(np.unique(bands[1]))


def test_write_ply_equals_ply_bytes_and_reads_back_with_a_comment(tmp_path):
    from core.formats.ply import _read_own_ply, ply_bytes, read_ply, write_ply

    rng = np.random.default_rng(1)
    V = rng.normal(size=(40, 3))
    F = rng.integers(0, 40, (70, 3)).astype(np.int32)
    C = rng.integers(0, 256, (40, 3)).astype(np.uint8)
    write_ply(tmp_path / "m.ply", V, F, C)
    assert (tmp_path / "m.ply").read_bytes() == ply_bytes(V, F, C)
    write_ply(tmp_path / "t.ply", V, F, C, coord="float", comment="true terrain, local NED")
    data = (tmp_path / "t.ply").read_bytes()
    assert data.startswith(b"ply\nformat binary_little_endian 1.0\ncomment true terrain, local NED\n"
                           b"element vertex 40\n")
    own = _read_own_ply(tmp_path / "t.ply")  # our layout whatever the comment: the numpy reader, not trimesh
    assert own is not None
    V2, F2, C2 = read_ply(tmp_path / "t.ply")
    np.testing.assert_allclose(V2, V.astype(np.float32))
    np.testing.assert_array_equal(F2, F)
    np.testing.assert_array_equal(C2, C)
