"""Per-factor error and Jacobian checks against numerical derivatives (as GTSAM's own tests do)."""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import W, X

from navigation import factors as F
from core.frames import rpy_to_matrix


def _pose(seed=0):
    rng = np.random.default_rng(seed)
    return gtsam.Pose3(gtsam.Rot3(rpy_to_matrix(*rng.normal(0, 0.3, 3))), rng.normal(0, 5, 3))


def _numerical_jacobian(factor, key, pose, eps=1e-6):
    def err(T):
        v = gtsam.Values()
        v.insert(key, T)
        return factor.unwhitenedError(v)
    e0 = err(pose)
    J = np.zeros((len(e0), 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        J[:, k] = (err(pose.retract(d)) - err(pose.retract(-d))) / (2 * eps)
    return J


def _analytic_jacobian(factor, key, pose):
    v = gtsam.Values()
    v.insert(key, pose)
    lin = factor.linearize(v)
    A, b = lin.jacobian()
    # undo whitening: the noise is isotropic/diagonal in these factors
    sig = factor.noiseModel().sigmas() if hasattr(factor.noiseModel(), "sigmas") else None
    return A * sig[:, None] if sig is not None else A


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_depth_factor_error_and_jacobian(seed):
    T = _pose(seed)
    arm = np.array([-0.45, 0.1, -0.15])
    z_true = T.translation()[2] + (T.rotation().matrix() @ arm)[2]
    f = F.depth_factor(X(0), z_true + 0.3, arm, 0.02)
    v = gtsam.Values()
    v.insert(X(0), T)
    assert f.unwhitenedError(v)[0] == pytest.approx(-0.3, abs=1e-12)
    np.testing.assert_allclose(_analytic_jacobian(f, X(0), T), _numerical_jacobian(f, X(0), T), atol=1e-6)


def test_depth_factor_invariant_to_yaw_with_zero_arm():
    T = _pose(3)
    f = F.depth_factor(X(0), 1.0, np.zeros(3), 0.02)
    v1, v2 = gtsam.Values(), gtsam.Values()
    v1.insert(X(0), T)
    v2.insert(X(0), gtsam.Pose3(gtsam.Rot3.Rz(1.0).compose(T.rotation()), T.translation()))
    assert f.unwhitenedError(v1)[0] == pytest.approx(f.unwhitenedError(v2)[0], abs=1e-12)


@pytest.mark.parametrize("dims", [(0, 1, 2), (0, 1)])
def test_position_factor_error_and_jacobian(dims):
    T = _pose(4)
    arm = np.array([-0.6, 0.0, -0.35])
    p = T.translation() + T.rotation().matrix() @ arm
    meas = p + np.array([1.0, -2.0, 0.5])
    noise = gtsam.noiseModel.Isotropic.Sigma(len(dims), 2.0)
    f = F.position_factor(X(0), meas, arm, noise, dims=dims)
    v = gtsam.Values()
    v.insert(X(0), T)
    np.testing.assert_allclose(f.unwhitenedError(v), -np.array([1.0, -2.0, 0.5])[list(dims)], atol=1e-12)
    np.testing.assert_allclose(_analytic_jacobian(f, X(0), T), _numerical_jacobian(f, X(0), T), atol=1e-6)


def test_attitude_factor_with_bias_measures_rotated_heading():
    """The compass reads Rz(b) R: at the true pose and true bias the error is zero; the rotation error is exact."""
    T = _pose(5)
    b = np.deg2rad(3.0)
    R_meas = gtsam.Rot3.Rz(b).matrix() @ T.rotation().matrix()
    cov = F.attitude_covariance(0.1, -0.05, np.deg2rad(0.3), np.deg2rad(1.0))
    f = F.attitude_factor(X(0), R_meas, T.translation(), cov, bias_key=W(0))
    v = gtsam.Values()
    v.insert(X(0), T)
    v.insert(W(0), gtsam.Pose3(gtsam.Rot3.Rz(-b), np.zeros(3)))
    e = f.unwhitenedError(v)
    np.testing.assert_allclose(e[:3], 0, atol=1e-9)
    assert F.heading_bias_rad(v.atPose3(W(0))) == pytest.approx(b)
    # a wrong bias shows up as a rotation residual of the same size
    v.update(W(0), gtsam.Pose3(gtsam.Rot3.Rz(-b - 0.01), np.zeros(3)))
    assert np.linalg.norm(f.unwhitenedError(v)[:3]) == pytest.approx(0.01, rel=1e-3)


def test_attitude_covariance_is_heading_about_world_z():
    """Level vehicle: the heading sigma goes to the body z rotation; pitched: it mixes into x."""
    c = F.attitude_covariance(0.0, 0.0, 0.01, 0.05)
    np.testing.assert_allclose(np.sqrt(np.diag(c[:3, :3])), [0.01, 0.01, 0.05])
    c = F.attitude_covariance(0.0, 0.5, 0.01, 0.05)
    assert c[0, 0] > 0.01 ** 2 * 1.5


def test_usbl_covariance_geometry():
    """Range noise along the line of sight, bearing noise across it, horizontally."""
    cov = F.usbl_covariance(np.array([0.0, 0.0, 0.0]) + [30.0, 0, 40.0], np.array([0.0, 0.0]), 5.0, 0.05, 9.0)
    u = np.array([30.0, 0, 40.0]) / 50.0
    assert u @ cov @ u == pytest.approx(25.0 + 0.01, rel=1e-6)
    assert cov[1, 1] == pytest.approx((50 * 0.05) ** 2 + 0.01, rel=1e-6)
    np.testing.assert_allclose(F.usbl_covariance(np.ones(3), np.array([np.nan, np.nan]), 5, 0.05, 9.0),
                               np.eye(3) * 81)


def test_between_factor_with_robust_kernel_downweights():
    i_T_j = np.eye(4)
    f = F.between_factor(X(0), X(1), i_T_j, np.eye(6) * 1e-4, robust_kind="cauchy", robust_k=3.0)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([10.0, 0, 0])))
    gauss = F.between_factor(X(0), X(1), i_T_j, np.eye(6) * 1e-4)
    assert f.error(v) < 0.01 * gauss.error(v)
