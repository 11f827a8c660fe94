"""GTSAM factors of the navigation graph, over Pose3 keys X(i) = world_T_body at pose i.

Pose perturbations are GTSAM's right-hand ones, xi = [omega, v] (rotation first): T' = T exp(xi), so
t' = t + R v and R' = R exp(omega). The Jacobians below follow from that.

Custom factors (Python, `gtsam.CustomFactor`): depth (1-D, on z of a lever arm point), position (USBL 3-D, GPS 2-D,
of a lever-arm point). Built-in ones: odometry and loop closures (BetweenFactorPose3), attitude (PriorFactorPose3 or
BetweenFactorPose3 against a heading-bias pose W, whose rotation part only is constrained; the translation part
gets a huge sigma so it carries no information).
"""

from __future__ import annotations

from functools import partial

import gtsam
import numpy as np

HUGE_SIGMA = 1e5  # m: "no information" on the translation part of attitude factors


def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def point_jacobian(R: np.ndarray, arm: np.ndarray) -> np.ndarray:
    """d(t + R a)/d xi for the right perturbation xi = [omega, v]: [-R [a]x, R] (3x6)."""
    return np.hstack([-R @ skew(arm), R])


def _depth_error(z_m: float, arm: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values,
                 H: list[np.ndarray] | None) -> np.ndarray:
    T = values.atPose3(this.keys()[0])
    R = T.rotation().matrix()
    e = np.array([T.translation()[2] + R[2] @ arm - z_m])
    if H is not None:
        H[0] = point_jacobian(R, arm)[2:3]
    return e


def depth_factor(key: int, z_m: float, arm_body_m: np.ndarray, sigma_m: float) -> gtsam.CustomFactor:
    """Unary factor: z (down) of the body point `arm_body_m` equals the pressure depth `z_m`."""
    noise = gtsam.noiseModel.Isotropic.Sigma(1, sigma_m)
    return gtsam.CustomFactor(noise, [key], partial(_depth_error, float(z_m), np.asarray(arm_body_m, float)))


def _position_error(p: np.ndarray, arm: np.ndarray, dims: tuple[int, ...], this: gtsam.CustomFactor,
                    values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
    T = values.atPose3(this.keys()[0])
    R = T.rotation().matrix()
    e = (T.translation() + R @ arm - p)[list(dims)]
    if H is not None:
        H[0] = point_jacobian(R, arm)[list(dims)]
    return e


def position_factor(key: int, position_m: np.ndarray, arm_body_m: np.ndarray, noise: gtsam.noiseModel.Base,
                    dims: tuple[int, ...] = (0, 1, 2)) -> gtsam.CustomFactor:
    """Unary factor: the world position of body point `arm_body_m` (axes `dims`) equals `position_m[dims]`.

    USBL uses dims (0, 1, 2), GPS (0, 1). `position_m` is always 3 long (unused axes ignored).
    """
    p = np.zeros(3)
    p[list(dims)] = np.asarray(position_m, float)[: len(dims)] if len(position_m) == len(dims) else \
        np.asarray(position_m, float)[list(dims)]
    return gtsam.CustomFactor(noise, [key], partial(_position_error, p, np.asarray(arm_body_m, float), tuple(dims)))


def euler_to_body_rate_jacobian(roll: float, pitch: float) -> np.ndarray:
    """Maps small (d roll, d pitch, d heading) of ZYX Euler angles to the body-frame rotation vector."""
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    return np.array([[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]])


def attitude_covariance(roll: float, pitch: float, sigma_rp_rad: float, sigma_heading_rad: float) -> np.ndarray:
    """6x6 covariance of an attitude factor in Pose3 tangent (rotation block from the Euler noise; huge translation)."""
    J = euler_to_body_rate_jacobian(roll, pitch)
    cov = np.zeros((6, 6))
    cov[:3, :3] = J @ np.diag([sigma_rp_rad ** 2, sigma_rp_rad ** 2, sigma_heading_rad ** 2]) @ J.T
    cov[3:, 3:] = np.eye(3) * HUGE_SIGMA ** 2
    return cov


def attitude_factor(key: int, world_R_body_meas: np.ndarray, translation_guess_m: np.ndarray, cov6: np.ndarray,
                    bias_key: int | None = None, bias_pose_guess: gtsam.Pose3 | None = None) -> gtsam.NonlinearFactor:
    """Roll, pitch and heading of X(key).

    Without `bias_key`: PriorFactorPose3 whose rotation is the measured attitude. With it: the compass reads
    Rz(b) world_R_body, and W = (Rz(-b), 0) is a pose variable, so BetweenFactorPose3(W, X) measures
    W^-1 X = (Rz(b) R, ...) = the reading. Only the rotation part carries information (huge translation sigma).
    """
    noise = gtsam.noiseModel.Gaussian.Covariance(cov6)
    if bias_key is None:
        return gtsam.PriorFactorPose3(key, gtsam.Pose3(gtsam.Rot3(world_R_body_meas), translation_guess_m), noise)
    W = bias_pose_guess if bias_pose_guess is not None else gtsam.Pose3()
    t_guess = W.rotation().matrix().T @ (np.asarray(translation_guess_m) - W.translation())
    return gtsam.BetweenFactorPose3(bias_key, key, gtsam.Pose3(gtsam.Rot3(world_R_body_meas), t_guess), noise)


def heading_bias_prior(bias_key: int, sigma_bias_rad: float) -> gtsam.PriorFactorPose3:
    """Prior on W = (Rz(-b), 0): roll/pitch of W pinned, yaw with the compass-bias prior, translation pinned."""
    sig = np.array([1e-4, 1e-4, sigma_bias_rad, 1e-2, 1e-2, 1e-2])  # tight, but conditioned
    return gtsam.PriorFactorPose3(bias_key, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig))


def heading_bias_rad(W: gtsam.Pose3) -> float:
    """The compass bias b of the bias pose W = (Rz(-b), 0)."""
    R = W.rotation().matrix()
    return float(-np.arctan2(R[1, 0], R[0, 0]))


def robust(noise: gtsam.noiseModel.Base, kind: str, k: float) -> gtsam.noiseModel.Base:
    """Wrap a Gaussian noise model in an M-estimator (huber | cauchy | geman_mcclure)."""
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
           "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure}[kind].Create(k)
    return gtsam.noiseModel.Robust.Create(est, noise)


def between_factor(key_i: int, key_j: int, i_T_j: np.ndarray, cov6: np.ndarray, robust_kind: str | None = None,
                   robust_k: float = 3.0) -> gtsam.BetweenFactorPose3:
    """Relative pose X_i^-1 X_j = i_T_j with a 6x6 covariance (rotation, translation) in frame j."""
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov6, float))
    if robust_kind:
        noise = robust(noise, robust_kind, robust_k)
    return gtsam.BetweenFactorPose3(key_i, key_j, gtsam.Pose3(np.asarray(i_T_j, float)), noise)


def usbl_covariance(position_ned_m: np.ndarray, ship_ne_m: np.ndarray, range_sigma_m: float, bearing_sigma_rad: float,
                    fallback_sigma_m: float) -> np.ndarray:
    """3x3 covariance of a USBL fix: range noise along the line of sight from the ship, bearing noise across it.

    Depth from the USBL is poorly known anyway (the pressure sensor is far better); it keeps the range sigma.
    Without a ship position: isotropic `fallback_sigma_m`.
    """
    if ship_ne_m is None or not np.all(np.isfinite(ship_ne_m)):
        return np.eye(3) * fallback_sigma_m ** 2
    d = np.array([position_ned_m[0] - ship_ne_m[0], position_ned_m[1] - ship_ne_m[1], position_ned_m[2]])
    sr = np.linalg.norm(d)
    if sr < 1e-6:
        return np.eye(3) * fallback_sigma_m ** 2
    u = d / sr
    hr = np.hypot(d[0], d[1])
    b = np.array([-d[1], d[0], 0.0]) / hr if hr > 1e-6 else np.array([0.0, 1.0, 0.0])
    c = np.cross(u, b)
    # elevation is assumed as good as bearing (angles of the same array)
    cov = (range_sigma_m ** 2 * np.outer(u, u) + (sr * bearing_sigma_rad) ** 2 * np.outer(b, b)
           + (sr * bearing_sigma_rad) ** 2 * np.outer(c, c))
    return cov + np.eye(3) * 0.01


# ---- C++ equivalents (gtsam.GPSFactor on the body origin), used by default for speed ----
# A CustomFactor calls back into Python for every error and Jacobian; inside Levenberg-Marquardt that costs far
# more than the C++ factors (GIL hand-offs; docs/performance.md), so the graph uses these unless
# NavConfig.python_factors is set. The
# lever arm is rotated once by the measured attitude (an error of |arm| x attitude error, about 1 cm here).

def depth_factor_fast(key: int, z_body_origin_m: float, sigma_m: float) -> gtsam.GPSFactor:
    """z of the body origin (pressure depth minus the rotated lever arm), no information on x, y."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([HUGE_SIGMA, HUGE_SIGMA, sigma_m]))
    return gtsam.GPSFactor(key, np.array([0.0, 0.0, float(z_body_origin_m)]), noise)


def position_factor_fast(key: int, p_body_origin_m: np.ndarray, noise: gtsam.noiseModel.Base) -> gtsam.GPSFactor:
    """World position of the body origin (the measured point minus the rotated lever arm)."""
    return gtsam.GPSFactor(key, np.asarray(p_body_origin_m, float), noise)
