"""The meshing stages end to end on the simulator's tiny dive, against its truth/ (terrain, texture ortho).

The stereo and SLAM products are stand-ins made from the truth (points ray-cast from the true terrain at random
pixels with stereo depth noise, the true camera trajectory), so this checks meshing alone, on the simulator's own
rendered images (lens distortion, strobes, attenuation, vignetting) and its terrain.
"""

import json

import numpy as np
import pytest

MESH_STAGES = ["pair_meshes", "fuse", "texture", "lod", "ortho"]
SETTINGS = ["mesh.cell_size_m=2.0", "mesh.fuse_image_scale=1.0", "mesh.texture_image_scale=1.0",
            "mesh.ortho_resolution_m=0.01", "mesh.bathymetry_resolution_m=0.02", "mesh.view_max_candidates=12"]


@pytest.fixture(scope="module")
def processed(tiny_dive, tmp_path_factory, helpers):
    from pipeline.config import load_config
    from pipeline.dive import Dive
    from pipeline.stages import all_stages, run_stages

    products = tmp_path_factory.mktemp("tiny_products")
    helpers.write_stereo_stand_in(tiny_dive, products)
    dive = Dive(tiny_dive, products)
    cfg = load_config("default", None, SETTINGS)
    stages = [s for s in all_stages() if s.name in MESH_STAGES]
    assert [s.name for s in stages] == MESH_STAGES
    summaries = run_stages(dive, cfg, stages)
    return dive, cfg, stages, summaries


@pytest.mark.slow
def test_mesh_stages_meet_the_truth_bands(processed, helpers):
    import open3d as o3d
    import rasterio

    from core.formats.ply import read_ply
    from meshing.raycast import cast_down, make_scene
    from core.trajectory import read_tum

    dive, cfg, _, _ = processed
    truth = dive.root / "truth"
    reports = {s: dive.load_report(s) for s in MESH_STAGES}
    assert all(r and r["status"] == "done" for r in reports.values())
    fuse = reports["fuse"]["result"]
    assert fuse["n_empty_cells"] == 0 and fuse["n_cells"] >= 4
    # pair_meshes measured each texture view once: DVL altitude (the simulator flies about 2 m up), footprint
    index = json.loads(dive.require("pairs_index").read_text())
    assert all(len(r["footprint_ne"]) >= 3 and r["left_image"] for r in index)
    alts = np.array([r["altitude_m"] for r in index], float)
    assert np.all(np.isfinite(alts)) and 1.0 < np.median(alts) < 4.0

    TV, TF, _ = read_ply(truth / "terrain.ply")
    V, F, C = read_ply(dive.require("model.ply"))
    assert C is not None and C.std() > 5
    traj = read_tum(truth / "camera_poses.tum")
    cal = dive.calibration
    seen = helpers.imaged_points(TV, traj.world_T_x, cal.K_left, cal.dist_left, cal.image_size)
    d = make_scene(TV, TF).compute_distance(o3d.core.Tensor(V.astype(np.float32))).numpy()
    assert np.median(d) < 0.01 and np.percentile(d, 95) < 0.03, (np.median(d), np.percentile(d, 95))
    dm = make_scene(V, F).compute_distance(o3d.core.Tensor(TV[seen].astype(np.float32))).numpy()
    assert np.mean(dm < 0.02) >= 0.95, f"coverage {np.mean(dm < 0.02):.3f}"

    with rasterio.open(dive.require("bathymetry")) as src:
        assert src.count == 3 and src.crs.to_epsg() == 32756
        assert src.descriptions == ("depth_m", "uncertainty_m", "count")
        depth = src.read(1)
        rr, cc = np.mgrid[0:src.height, 0:src.width]
        x, y = rasterio.transform.xy(src.transform, rr.ravel(), cc.ravel())
    from pyproj import Transformer

    frame = dive.local_frame
    e, n = Transformer.from_crs("EPSG:32756", frame.proj4, always_xy=True).transform(np.array(x), np.array(y))
    zt, _ = cast_down(make_scene(TV, TF), n.reshape(depth.shape), e.reshape(depth.shape), float(TV[:, 2].min() - 1))
    ok = np.isfinite(depth) & np.isfinite(zt)
    rmse = float(np.sqrt(np.mean((depth[ok] - zt[ok]) ** 2)))
    assert ok.sum() > 1000 and rmse < 0.02, f"bathymetry RMSE {rmse:.4f} m"

    err = _ortho_error_px(dive.require("orthomosaic"), truth / "texture_ortho.tif", frame)
    assert len(err) > 100 and np.median(err) < 2.0, f"orthomosaic error median {np.median(err):.2f} px"


def _ortho_error_px(ortho_path, truth_path, frame):
    """SIFT matches between the orthomosaic and the true texture resampled onto its grid: distances in pixels."""
    import cv2
    import rasterio
    from pyproj import Transformer

    with rasterio.open(ortho_path) as s:
        img = s.read([1, 2, 3]).transpose(1, 2, 0)
        alpha = s.read(4) > 0
        T, crs = s.transform, s.crs
    with rasterio.open(truth_path) as s:
        truth = np.ascontiguousarray(s.read([1, 2, 3]).transpose(1, 2, 0))
        Tt, crs_t = s.transform, s.crs
    h, w = img.shape[:2]
    rr, cc = np.mgrid[0:h, 0:w]
    x, y = T.c + (cc + 0.5) * T.a, T.f + (rr + 0.5) * T.e
    xt, yt = Transformer.from_crs(crs.to_wkt(), crs_t.to_wkt(), always_xy=True).transform(x, y)
    col, row = (xt - Tt.c) / Tt.a - 0.5, (yt - Tt.f) / Tt.e - 0.5
    tr = cv2.remap(truth, col.astype(np.float32), row.astype(np.float32), cv2.INTER_LINEAR)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), alpha.astype(np.uint8))
    k2, d2 = sift.detectAndCompute(cv2.cvtColor(tr, cv2.COLOR_RGB2GRAY), None)
    good = [a for a, b in cv2.BFMatcher().knnMatch(d1, d2, k=2) if a.distance < 0.7 * b.distance]
    p1 = np.array([k1[g.queryIdx].pt for g in good])
    p2 = np.array([k2[g.trainIdx].pt for g in good])
    return np.linalg.norm(p1 - p2, axis=1)


@pytest.mark.slow
def test_products_are_georeferenced_and_complete(processed):
    import rasterio

    dive, _, _, _ = processed
    p = dive.products
    for rel in ["meshing/model.ply", "meshing/model.obj", "meshing/model.mtl", "meshing/model.glb",
                "meshing/model.crs.json", "meshing/model.prj", "meshing/tiles/tileset.json",
                "ortho/orthomosaic.tif", "ortho/bathymetry.tif"]:
        assert (p / rel).is_file() and (p / rel).stat().st_size > 0, rel
    side = json.loads((p / "meshing/model.crs.json").read_text())
    assert side["crs"] == "EPSG:32756" and len(side["offset_xyz_m"]) == 3
    ts = json.loads((p / "meshing/tiles/tileset.json").read_text())
    for child in ts["root"]["children"]:
        node = child
        while node:
            assert (p / "meshing/tiles" / node["content"]["uri"]).is_file()
            node = (node.get("children") or [None])[0]
    with rasterio.open(p / "ortho/orthomosaic.tif") as src:
        assert src.count == 4 and src.crs.to_epsg() == 32756
        assert src.profile.get("tiled") or src.block_shapes[0][0] < src.height
        assert abs(src.transform.a - 0.01) < 1e-9
    assert not list((p / "meshing").rglob("*.tmp*")), "temporary files left behind"


@pytest.mark.slow
def test_rerun_skips_fresh_stages(processed):
    from pipeline.stages import run_stages

    dive, cfg, stages, _ = processed
    summaries = run_stages(dive, cfg, stages)
    assert all(s.get("skipped") for s in summaries)


@pytest.mark.slow
def test_a_new_trajectory_remakes_the_pair_meshes_and_cells(processed):
    """Items on disk are reused only when made from the same inputs: a shifted trajectory moves the model."""
    from core.formats.ply import read_ply
    from core.trajectory import Trajectory, read_tum, write_tum
    from pipeline.stages import run_stages

    dive, cfg, stages, _ = processed
    before, _, _ = read_ply(dive.require("fused"))
    traj = read_tum(dive.require("slam.tum"))
    T = traj.world_T_x.copy()
    T[:, 0, 3] += 0.05
    write_tum(dive.trajectory("slam"), Trajectory(traj.stamp_s, T))
    run_stages(dive, cfg, [s for s in stages if s.name in ("pair_meshes", "fuse")])
    after, _, _ = read_ply(dive.require("fused"))
    assert abs(np.median(after[:, 0]) - np.median(before[:, 0]) - 0.05) < 0.01
