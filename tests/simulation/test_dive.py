"""The written dive: ACFR layout read back by the project's own readers, truth files, resuming, `seafloor check`."""

import numpy as np
import pytest
import yaml

import simulation
from simulation.dive_writer import write_images, write_simulated


@pytest.fixture(scope="module")
def tiny_sim():
    return simulation.simulate_nav("tiny", 3)  # the same dive as the session's tiny_dive fixture (seed 3)


def test_tiny_dive_reads_back_as_simulated(tiny_dive, tiny_sim):
    from core.trajectory import read_tum
    from core.dive_spec import load_dive_spec
    from core.formats.load import load_calibration, load_nav

    sim = tiny_sim
    spec = load_dive_spec(tiny_dive / "dive.yaml")
    assert spec == sim.spec and spec.truth == "truth" and spec.images.bayer == "RGGB"
    nav = load_nav(tiny_dive, spec)
    # Stamps and values survive the RAW.auv text (1 ms stamps, 5 decimals of m/s, 5 of degrees).
    np.testing.assert_allclose(nav.dvl.stamp_s, sim.nav.dvl.stamp_s, atol=1e-3)
    np.testing.assert_allclose(nav.dvl.velocity_body_mps, sim.nav.dvl.velocity_body_mps, atol=1e-5)
    np.testing.assert_allclose(nav.depth.depth_m, sim.nav.depth.depth_m, atol=1e-4)
    dh = np.angle(np.exp(1j * (nav.attitude.heading_rad - sim.nav.attitude.heading_rad)))
    assert np.abs(dh).max() < 1e-6
    np.testing.assert_allclose(nav.usbl.position_ned_m, sim.nav.usbl.position_ned_m, atol=1e-3)
    assert nav.images.left == sim.images.left and nav.images.right == sim.images.right
    cal = load_calibration(tiny_dive, spec)
    np.testing.assert_allclose(cal.K_left, sim.calibration.K_left, rtol=1e-9)
    np.testing.assert_allclose(cal.right_t_left_m, sim.calibration.right_t_left_m, atol=1e-9)
    truth = read_tum(tiny_dive / "truth" / "camera_poses.tum")
    assert len(truth) == len(sim.images)
    np.testing.assert_allclose(truth.positions_xyz, sim.truth_cam.positions_xyz, atol=1e-6)
    np.testing.assert_allclose(truth.rotations, sim.truth_cam.rotations, atol=1e-8)
    np.testing.assert_allclose(truth.stamp_s, sim.images.stamp_s, atol=1e-6)


def test_truth_rasters_and_mesh(tiny_dive, tiny_sim):
    import rasterio

    from core.geo import LocalFrame

    terrain = tiny_sim.terrain
    frame = LocalFrame(tiny_sim.config.origin_latitude_deg, tiny_sim.config.origin_longitude_deg)
    with rasterio.open(tiny_dive / "truth" / "texture_ortho.tif") as ds:
        assert ds.crs is not None and ds.count == 3
        img = ds.read()
        # Pixel centre (row, col) -> (north, east) through the GeoTIFF transform; its colour is the albedo there.
        rows, cols = np.meshgrid(np.arange(10, ds.height - 10, 37), np.arange(10, ds.width - 10, 41), indexing="ij")
        xs, ys = rasterio.transform.xy(ds.transform, rows.ravel(), cols.ravel())
        expect = terrain.albedo(np.array(ys), np.array(xs), ds.res[0], 2.0) * 255
        got = img[:, rows.ravel(), cols.ravel()].T
        assert np.abs(got - expect).max() < 1.0
        # The CRS is the dive's local transverse Mercator: its easting/northing are local east/north.
        from pyproj import CRS

        assert CRS.from_user_input(ds.crs.to_wkt()).equals(CRS.from_proj4(frame.proj4))
    with rasterio.open(tiny_dive / "truth" / "habitat.tif") as ds:
        hab = ds.read(1)
        assert set(np.unique(hab)) <= {0, 1, 2, 3} and len(np.unique(hab)) >= 2
        np.testing.assert_array_equal(hab[::-1], terrain.habitat)
    with rasterio.open(tiny_dive / "truth" / "bathymetry.tif") as ds:
        np.testing.assert_allclose(ds.read(1)[::-1], terrain.depth_m, atol=1e-5)
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(tiny_dive / "truth" / "terrain.ply"))
    v = np.asarray(mesh.vertices)
    assert len(v) == terrain.depth_m.size and len(mesh.triangles) == 2 * (terrain.shape[0] - 1) * (terrain.shape[1] - 1)
    np.testing.assert_allclose(v[:, 2], terrain.depth_m.ravel(), atol=1e-4)
    assert mesh.has_vertex_colors()
    import yaml

    noise = yaml.safe_load((tiny_dive / "truth" / "noise.yaml").read_text())
    assert noise["config"]["dvl_scale_error"] == 0.003 and noise["realised"]["dvl_scale_error"] == 0.003
    assert noise["seed"] == 3


def test_interrupted_simulate_resumes_and_refuses_other_settings(tmp_path):
    from core.errors import DiveLayoutError

    sim = simulation.simulate_nav("tiny", 5, {"survey": {"length_m": 1.2, "width_m": 1.2, "turn_radius_m": 0.4,
                                                         "loop_overrun_m": 0.2}})
    out = write_simulated(tmp_path / "d", sim, images=True, progress=False)
    folder = out / sim.spec.images.folder
    names = sorted(p.name for p in folder.iterdir())
    assert len(names) == 2 * len(sim.images) and not any(n.startswith(".") for n in names)
    victim = folder / sim.images.left[3]
    before = victim.read_bytes()
    victim.unlink()
    (folder / f".{victim.stem}.k2j3.tmp.tif").write_bytes(before[:100])  # what a SIGKILL mid-write leaves
    stamp = (folder / sim.images.left[0]).stat().st_mtime_ns
    write_simulated(out, sim, images=True, progress=False)  # resume: only the missing pair is rendered again
    assert victim.read_bytes() == before and (folder / sim.images.left[0]).stat().st_mtime_ns == stamp
    assert sorted(p.name for p in folder.iterdir()) == names
    other = simulation.simulate_nav("tiny", 6, {"survey": {"length_m": 1.2, "width_m": 1.2, "turn_radius_m": 0.4,
                                                           "loop_overrun_m": 0.2}})
    with pytest.raises(DiveLayoutError, match="other settings or seed"):
        write_simulated(out, other, images=False)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "a.txt").write_text("x")
    with pytest.raises(DiveLayoutError, match="not a simulated dive"):
        write_simulated(tmp_path / "x", other, images=False)


def _usbl_far(res) -> tuple[int, list]:
    """(how many USBL fixes check found far from dead reckoning, the other problems)."""
    far = [p for p in res.problems if p.what.startswith("USBL fix far from dead reckoning: ")]
    n = sum(int(p.what.split(": ")[1].split()[0]) for p in far)
    return n, [p for p in res.problems if p not in far]


def test_check_accepts_the_tiny_dive(tiny_dive):
    from pipeline.inspect_dive import check_dive

    res = check_dive(tiny_dive)
    # the one warning a clean simulated dive earns: the USBL outliers the simulator injects, each found
    far, rest = _usbl_far(res)
    assert res.ok and not rest, [p.what for p in rest]
    assert far == yaml.safe_load((tiny_dive / "truth" / "noise.yaml").read_text())["realised"]["usbl_outliers"]
    assert res.n_pairs == 42
    fe = res.calibration["features"]
    assert fe["n_matches"] > 500 and fe["dy_median_px"] < 0.3


@pytest.mark.parametrize("preset", ["demo", pytest.param("survey", marks=pytest.mark.slow)])
def test_check_accepts_preset_dives(tmp_path, preset):
    """demo and survey: every navigation and truth file, and the three pairs that `check` reads (first, middle,
    last); the rest of the images are left out to keep the test fast (check reports them as not on disk)."""
    from pipeline.inspect_dive import check_dive

    sim = simulation.simulate_nav(preset, 1)
    out = write_simulated(tmp_path / preset, sim, images=False, progress=False)
    n = len(sim.images)
    write_images(out, sim, progress=False, only=[0, (n - 1) // 2, n - 1])
    res = check_dive(out)
    assert res.ok, [p.what for p in res.problems if p.fatal]
    far, rest = _usbl_far(res)
    assert far == int(np.sum(sim.errors.usbl_outlier))
    assert [p.what for p in rest] == [
        f"{2 * n - 6} of {2 * n} paired images are not on disk, e.g. {sim.images.left[1]}"]
    assert res.n_pairs == n
    assert res.calibration["image_size"] == list(sim.calibration.image_size)
    assert res.calibration["features"]["dy_median_px"] < 0.3


@pytest.mark.slow
def test_check_of_the_navigation_only_nav4h_dive(tmp_path):
    """nav4h is written without images (--no-images): `check` accepts it as a navigation-only dive: every
    navigation stream and the calibration pass, and the missing image folder is a warning, not fatal."""
    from pipeline.inspect_dive import check_dive

    sim = simulation.simulate_nav("nav4h", 0)
    out = write_simulated(tmp_path / "nav4h", sim, images=False, progress=False)
    res = check_dive(out)
    n = len(sim.images)
    assert res.ok, [str(p) for p in res.problems if p.fatal]
    assert any(f"{2 * n} of {2 * n} paired images are not on disk" in p.what and "navigation only" in p.what
               for p in res.problems if not p.fatal)
    names = {s.name for s in res.streams}
    assert {"DVL", "depth", "attitude", "USBL", "GPS"} <= names and res.n_pairs == n
    dvl = res.streams[0]
    assert dvl.count == len(sim.nav.dvl.stamp_s)


def test_parallel_rendering_writes_the_same_images(tmp_path, tiny_dive, tiny_sim):
    """Two spawned render processes give byte-identical images to the session's in-process tiny dive."""
    out = write_simulated(tmp_path / "p", tiny_sim, images=False, progress=False)
    assert write_images(out, tiny_sim, workers=2, progress=False, only=[0, 1, 2, 3]) == 4
    folder = tiny_sim.spec.images.folder
    for i in range(4):
        for name in (tiny_sim.images.left[i], tiny_sim.images.right[i]):
            assert (out / folder / name).read_bytes() == (tiny_dive / folder / name).read_bytes()
