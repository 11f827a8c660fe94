import numpy as np
import pytest

from core.formats.constraints import LoopClosureRow, read_loop_closures_csv, write_loop_closures_csv
from core.frames import make_pose, rpy_to_matrix
from core.measurements import RelativePoseConstraint
from core.errors import SensorDataError


def _rows():
    rng = np.random.default_rng(0)
    rows = []
    for k in range(3):
        T = make_pose(rpy_to_matrix(*rng.normal(0, 0.3, 3)), rng.normal(0, 2, 3))
        A = rng.normal(size=(6, 6))
        cov = A @ A.T * 1e-3 + np.eye(6) * 1e-4
        c = RelativePoseConstraint(i=k, j=k + 10, cam_i_T_cam_j=T, covariance=cov, n_inliers=50 + k)
        rows.append(LoopClosureRow(c, 100.0 + k, 200.0 + k, accepted=k != 1, reason="ok" if k != 1 else "few, inliers"))
    return rows


def test_roundtrip(tmp_path):
    rows = _rows()
    p = tmp_path / "loop_closures.csv"
    write_loop_closures_csv(p, rows)
    back = read_loop_closures_csv(p)
    assert len(back) == 3
    for a, b in zip(rows, back):
        assert (a.constraint.i, a.constraint.j, a.accepted) == (b.constraint.i, b.constraint.j, b.accepted)
        np.testing.assert_allclose(a.constraint.cam_i_T_cam_j, b.constraint.cam_i_T_cam_j, atol=1e-8)
        np.testing.assert_allclose(a.constraint.covariance, b.constraint.covariance, rtol=1e-7, atol=1e-14)
        assert b.constraint.n_inliers == a.constraint.n_inliers
        assert b.stamp_i_s == pytest.approx(a.stamp_i_s)
    assert back[1].reason == "few; inliers"


def test_empty_list_roundtrip(tmp_path):
    p = tmp_path / "lc.csv"
    write_loop_closures_csv(p, [])
    assert read_loop_closures_csv(p) == []


@pytest.mark.parametrize("mutate,match", [
    (lambda cols: cols[:-1], "columns, expected 50"),
    (lambda cols: cols[:7] + ["abc"] + cols[8:], "non-numeric"),
    (lambda cols: cols[:7] + ["2.0"] + cols[8:], "quaternion has norm"),
    (lambda cols: cols[:-2] + ["7"] + cols[-1:], "accepted must be 0 or 1"),
])
def test_bad_rows_name_file_and_line(tmp_path, mutate, match):
    p = tmp_path / "lc.csv"
    write_loop_closures_csv(p, _rows())
    lines = p.read_text().splitlines()
    lines[2] = ",".join(mutate(lines[2].split(",")))
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(SensorDataError, match=rf"lc.csv:3: .*{match}"):
        read_loop_closures_csv(p)


def test_bad_header(tmp_path):
    p = tmp_path / "lc.csv"
    p.write_text("i,j,foo\n")
    with pytest.raises(SensorDataError, match="lc.csv:1: header"):
        read_loop_closures_csv(p)
