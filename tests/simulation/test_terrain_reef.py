"""The reef terrain (steep-walled bommies) and the reef preset: steepness, mound heights, the vehicle's altitude and
what the camera sees."""

import numpy as np
import pytest

import simulation


@pytest.fixture(scope="module")
def reef_sim():
    return simulation.simulate_nav("reef", 0)


def _steep_share(terrain, area_ne, deg):
    """Share of the true surface area (3D) inside the survey area that is steeper than deg."""
    V, F = terrain.mesh()
    v = V[F]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    a = np.linalg.norm(fn, axis=1)
    c = v.mean(axis=1)
    (n0, n1), (e0, e1) = area_ne
    inside = (c[:, 0] > n0) & (c[:, 0] < n1) & (c[:, 1] > e0) & (c[:, 1] < e1)
    steep = np.abs(fn[:, 2]) < np.cos(np.deg2rad(deg)) * a
    return a[inside & steep].sum() / a[inside].sum()


def test_reef_terrain_is_steep_where_the_dome_terrain_is_not(reef_sim):
    area = reef_sim.plan.area_ne
    assert _steep_share(reef_sim.terrain, area, 70) > 0.2
    assert _steep_share(reef_sim.terrain, area, 80) > 0.15  # near-vertical, not merely steep
    dome = simulation.simulate_nav("reef", 0, {"terrain": {"mound_profile": "dome"}})
    assert _steep_share(dome.terrain, area, 70) < 0.05


def test_reef_mounds_stand_1_to_2_m_above_the_plain(reef_sim):
    t = reef_sim.terrain
    (n0, n1), (e0, e1) = reef_sim.plan.area_ne
    mounds = [m for m in t.mounds if n0 <= m[0] <= n1 and e0 <= m[1] <= e1]
    assert len(mounds) >= 4
    N, E = np.meshgrid(t.north_m, t.east_m, indexing="ij")
    for mn, me, h, r in mounds:
        assert 1.0 <= h <= 2.0
        d = np.hypot(N - mn, E - me)
        top = t.depth_m[d < 0.5 * r].min()
        plain = np.median(t.depth_m[(d > 1.8 * r) & (d < 2.2 * r)])  # beyond the rubble skirt
        # the generated height, plus or minus the coral heads on top and the plain's own relief
        assert 0.9 <= plain - top <= 2.4, (mn, me, h, plain - top)
        assert abs((plain - top) - h) < 0.4


def test_reef_survey_keeps_the_camera_well_above_the_bommies(reef_sim):
    m = reef_sim.motion
    t0, t1 = m.survey_window_s
    on = (m.stamp_s >= t0) & (m.stamp_s <= t1)
    assert m.altitude_cam_m[on].min() > 2.5
    assert 2 <= len(reef_sim.nav.images.stamp_s) <= 400  # a small dive: renders in minutes on 2 cores


def test_reef_images_see_the_seafloor_and_a_wall(reef_sim):
    """The pair whose camera is nearest a bommie's wall: every pixel's ray hits the terrain, the exposure is not
    clipped, and part of the image is wall."""
    sim = reef_sim
    mn, me, h, r = sim.terrain.mounds[0]
    C = sim.truth_cam.positions_xyz
    i = int(np.argmin(np.abs(np.hypot(C[:, 0] - mn, C[:, 1] - me) - r)))
    pair = simulation.render_pair(sim, i, return_hits=True)
    hits = pair.hits_left
    assert np.isfinite(hits).all()
    img = pair.left_bayer16 >> 4
    assert np.percentile(img, 99) < 4000 and np.percentile(img, 5) > 20
    # walls: neighbouring pixels' hits more than 5 cm apart in depth
    z = hits.reshape(img.shape + (3,))[..., 2]
    assert (np.abs(np.diff(z, axis=1)) > 0.05).mean() > 0.005
