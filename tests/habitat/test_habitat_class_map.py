import numpy as np
import pytest

from habitat.class_map import COLOURS, NO_DATA, colour_table, rasterise


def _brute_force(centres, half, classes, res, n_classes):
    """The rule cell by cell: majority of the covering footprints, ties to the nearest centre then the lower class."""
    grid, north_max, east_min = rasterise(centres, half, classes, res, n_classes)  # grid geometry only
    out = np.full(grid.shape, NO_DATA, np.uint8)
    for r in range(grid.shape[0]):
        for c in range(grid.shape[1]):
            n, e = north_max - (r + 0.5) * res, east_min + (c + 0.5) * res
            cover = (np.abs(centres[:, 0] - n) <= half[:, 0]) & (np.abs(centres[:, 1] - e) <= half[:, 1])
            if not cover.any():
                continue
            votes = np.bincount(classes[cover], minlength=n_classes)
            tied = np.flatnonzero(votes == votes.max())
            dist = np.full(n_classes, np.inf)
            for i in np.flatnonzero(cover):
                dist[classes[i]] = min(dist[classes[i]], np.hypot(centres[i, 0] - n, centres[i, 1] - e))
            out[r, c] = tied[np.argmin(dist[tied])]
    return out


def test_two_images_side_by_side_make_two_halves():
    centres = np.array([[1.0, 1.0], [1.0, 3.0]])  # (north, east): image 0 west, image 1 east
    half = np.array([[1.0, 1.0], [1.0, 1.0]])
    grid, north_max, east_min = rasterise(centres, half, np.array([0, 1]), 0.5, 2)
    assert grid.dtype == np.uint8 and grid.shape == (4, 8)
    assert (north_max, east_min) == (2.0, 0.0)
    assert (grid[:, :4] == 0).all() and (grid[:, 4:] == 1).all()


def test_rows_run_north_to_south():
    centres = np.array([[3.0, 1.0], [1.0, 1.0]])  # image 0 north of image 1
    grid, north_max, _ = rasterise(centres, np.ones((2, 2)), np.array([0, 1]), 1.0, 2)
    assert north_max == 4.0
    np.testing.assert_array_equal(grid[:, 0], [0, 0, 1, 1])


def test_overlap_takes_the_majority():
    centres = np.array([[0.0, 0.0], [0.0, 0.2], [0.0, -0.2]])
    half = np.array([[1.0, 1.0], [0.5, 0.5], [0.5, 0.5]])
    grid, north_max, east_min = rasterise(centres, half, np.array([2, 1, 1]), 0.1, 3)
    # cells covered by both class-1 images (east -0.3..0.3 of the middle) vote 1; the rest of the big footprint 2
    r, c = int((north_max - 0.0) / 0.1), int((0.0 - east_min) / 0.1)
    assert grid[r, c] == 1
    assert grid[0, 0] == 2 and grid[-1, -1] == 2


def test_tie_goes_to_the_nearest_centre():
    centres = np.array([[0.0, 0.0], [0.0, 1.0]])
    half = np.array([[1.0, 1.0], [1.0, 1.0]])  # overlap east 0..1: each half goes to the nearer image
    grid, _, east_min = rasterise(centres, half, np.array([1, 0]), 0.25, 2)
    east = east_min + (np.arange(grid.shape[1]) + 0.5) * 0.25
    np.testing.assert_array_equal(grid[0], np.where(east < 0.5, 1, 0))


def test_uncovered_cells_are_no_data():
    centres = np.array([[0.0, 0.0], [10.0, 10.0]])
    grid, _, _ = rasterise(centres, np.full((2, 2), 0.5), np.array([0, 1]), 0.5, 2)
    assert grid.shape == (22, 22)
    assert (grid == 0).sum() == 4 and (grid == 1).sum() == 4 and (grid == NO_DATA).sum() == 22 * 22 - 8


def test_a_footprint_smaller_than_a_cell_marks_its_own_cell():
    grid, north_max, east_min = rasterise(np.array([[0.3, 0.7]]), np.array([[0.01, 0.01]]), np.array([0]), 1.0, 1)
    assert grid.shape == (1, 1) and grid[0, 0] == 0 and (north_max, east_min) == (1.0, 0.0)


def test_vectorised_votes_match_the_rule_cell_by_cell():
    rng = np.random.default_rng(3)
    n = 40
    centres = np.c_[rng.uniform(0, 6, n), rng.uniform(0, 9, n)]
    half = np.c_[rng.uniform(0.3, 1.2, n), rng.uniform(0.3, 1.5, n)]
    classes = rng.integers(0, 4, n)
    grid, _, _ = rasterise(centres, half, classes, 0.3, 4)
    np.testing.assert_array_equal(grid, _brute_force(centres, half, classes, 0.3, 4))


def test_chunks_give_the_same_map(monkeypatch):
    import habitat.class_map as cm

    rng = np.random.default_rng(4)
    centres = np.c_[np.linspace(0, 50, 300), rng.uniform(0, 3, 300)]
    half, classes = np.full((300, 2), 1.0), rng.integers(0, 3, 300)
    whole = rasterise(centres, half, classes, 0.25, 3)[0]
    monkeypatch.setattr(cm, "_PAIRS_PER_CHUNK", 100)
    np.testing.assert_array_equal(rasterise(centres, half, classes, 0.25, 3)[0], whole)


def test_rasterise_validates_input():
    ok = dict(centres_ne=np.zeros((2, 2)), half_extent_m=np.ones((2, 2)), classes=np.array([0, 1]),
              resolution_m=0.5, n_classes=2)
    for key, value, match in [("centres_ne", np.zeros((2, 3)), r"\(n, 2\)"),
                              ("half_extent_m", np.ones((3, 2)), r"\(2, 2\)"),
                              ("classes", np.array([0.0, 1.0]), "integer"),
                              ("classes", np.array([0, 2]), r"0\.\.1"),
                              ("resolution_m", 0.0, "> 0"),
                              ("n_classes", 255, "n_classes")]:
        with pytest.raises(ValueError, match=match):
            rasterise(**{**ok, key: value})


def test_colour_table():
    table = colour_table(5)
    assert set(table) == {0, 1, 2, 3, 4, NO_DATA} and table[NO_DATA][3] == 0
    assert len({table[i] for i in range(5)}) == 5 and all(len(v) == 4 for v in table.values())
    assert len(set(COLOURS)) == len(COLOURS)
