"""Does the noise model fit the dive? Per-sensor consistency statistics of a solved navigation, without truth.

A navigation whose noise settings (`NavConfig`) are wrong still solves; only its covariances lie. These statistics
use the measurements themselves to say which setting is off and what value the data suggest:

* USBL, per fix, in the fix's own axes (range along the line of sight from the ship, bearing across it): the
  squared residual against what the noise model predicts. A fix in the graph pulled the solution towards itself, so
  its expected squared residual is sigma^2 - (H P H^T) (P: the pose's posterior covariance; the leverage); a fix
  left out (`usbl_mode: descent_ascent`, or any fix against dead reckoning) is an innovation, expected
  sigma^2 + H P H^T. The variance factor s^2 = sum(observed) / sum(expected) is ~chi2_nu / nu for a right model;
  a rejected test suggests sigma * s (`usbl_range_sigma_m`, `usbl_bearing_sigma_deg`).
* Depth: the same variance factor over the depth factors (`depth_sigma_m`).
* Position covariance of the solution between fixes (what the 2-sigma share against truth measures): the mean
  innovation of the fixes left out over windows of `window_s`, against the mean USBL covariance (with the USBL
  sigmas the data suggest, if those were rejected) plus the pose covariance (taken as fully correlated within a
  window, which overstates it: a rejection is not an artefact of that assumption). Averaging shrinks the white USBL
  noise but not the navigation's slowly varying error, so an over-confident covariance shows. Share of windows
  inside their 2-sigma ellipse, and a chi2 test of their sum.
* Dead reckoning against the fixes: the heading rotation and DVL scale (and a horizontal shift) that best fit the
  DR onto the fixes, against `heading_bias_sigma_deg` and `dvl_scale_sigma`.

Every test has level `alpha` (two-sided for variance factors; the variance factors are reported either way);
`suggest` lists "nav.<setting>": value for each setting found optimistic (too small a sigma: over-confident
covariances, inliers flagged as outliers), and `findings` says it in words (the stage reports carry both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2 as chi2_dist

from navigation.config import NavConfig
from navigation.factors import point_jacobian, usbl_covariance
from core.trajectory import Trajectory

TWO_SIGMA_P = 0.9544997361036416


@dataclass
class FixSet:
    """Position fixes of one sensor against a solution: fix k is seen from pose `node[k]` of the trajectory."""

    stamp_s: np.ndarray  # (N,)
    node: np.ndarray  # (N,) index into the trajectory the statistics are computed against
    arm: np.ndarray  # (N, 3) node's body frame -> sensor at the fix time
    z: np.ndarray  # (N, 3) measured NED position
    cov: np.ndarray  # (N, 3, 3) its covariance under the noise settings
    ship_ne: np.ndarray  # (N, 2) ship position (NaN: unknown, no line of sight)
    used: np.ndarray  # (N,) bool: the solution used the fix
    outlier: np.ndarray  # (N,) bool: flagged by the solution (left out here)


def usbl_fixes_of_graph(graph, outlier: np.ndarray | None) -> FixSet | None:
    """The USBL fixes of a NavGraph (used by its solve or not) against its body trajectory at the graph nodes."""
    rows = graph.usbl_rows
    if not rows:
        return None
    ship = _ship_of(graph.nav, np.array([r[0] for r in rows]))
    n = len(rows)
    return FixSet(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], int),
                  np.array([r[2] for r in rows]).reshape(n, 3), np.array([r[3] for r in rows]).reshape(n, 3),
                  np.array([r[4] for r in rows]).reshape(n, 3, 3), ship, np.array([r[5] >= 0 for r in rows]),
                  np.zeros(n, bool) if outlier is None else np.asarray(outlier, bool))


def usbl_fixes_for_dead_reckoning(dr, nav, body_T_sensors: dict, cfg: NavConfig) -> FixSet | None:
    """Every usable USBL fix against a DeadReckoningResult's body grid (none of them used by the DR)."""
    from navigation.dead_reckoning import usable_usbl

    if nav.usbl is None or len(nav.usbl.stamp_s) == 0:
        return None
    u, _ = usable_usbl(nav, cfg, {})
    t = dr.body.stamp_s
    inside = (u.stamp_s >= t[0]) & (u.stamp_s <= t[-1])
    if not inside.any():
        return None
    ts, v = u.stamp_s[inside], u.values[inside]
    k = np.clip(np.searchsorted(t, ts), 1, len(t) - 1)
    node = np.where(np.abs(t[k] - ts) < np.abs(t[k - 1] - ts), k, k - 1)
    arm = np.tile(body_T_sensors.get("usbl", np.eye(4))[:3, 3], (len(ts), 1))
    sb = np.deg2rad(cfg.usbl_bearing_sigma_deg)
    cov = np.array([usbl_covariance(r[:3], r[3:5], cfg.usbl_range_sigma_m, sb, cfg.usbl_sigma_m) for r in v])
    n = len(ts)
    return FixSet(ts, node, arm, v[:, :3], cov, v[:, 3:5], np.zeros(n, bool), np.zeros(n, bool))


def _ship_of(nav, stamps: np.ndarray) -> np.ndarray:
    u = nav.usbl
    if u is None or u.ship_ne_m is None:
        return np.full((len(stamps), 2), np.nan)
    k = np.clip(np.searchsorted(u.stamp_s, stamps), 0, len(u.stamp_s) - 1)
    return np.asarray(u.ship_ne_m, float)[k]


def _fix_axes(fx: FixSet) -> np.ndarray:
    """(N, 3, 3) rows: line of sight from the ship u, bearing direction b (horizontal, across), c = u x b."""
    out = np.tile(np.eye(3), (len(fx.stamp_s), 1, 1))
    for k in range(len(fx.stamp_s)):
        if not np.all(np.isfinite(fx.ship_ne[k])):
            continue
        d = np.array([fx.z[k, 0] - fx.ship_ne[k, 0], fx.z[k, 1] - fx.ship_ne[k, 1], fx.z[k, 2]])
        hr = np.hypot(d[0], d[1])
        if np.linalg.norm(d) < 1e-6 or hr < 1e-6:
            continue
        u = d / np.linalg.norm(d)
        b = np.array([-d[1], d[0], 0.0]) / hr
        out[k] = np.stack([u, b, np.cross(u, b)])
    return out


def _variance_factor(obs: np.ndarray, expected: np.ndarray, weight: np.ndarray, alpha: float) -> dict:
    """s^2 = sum(obs) / sum(expected), both in units of the modelled variance (weight = 1 / modelled variance), with
    the two-sided chi2 acceptance interval for its effective degrees of freedom."""
    nu = float(np.sum(expected * weight))
    if nu < 1.0:
        return {"n": int(len(obs)), "dof": nu, "variance_factor": float("nan"), "scale": float("nan"),
                "accepted": True}
    s2 = float(np.sum(obs * weight) / nu)
    lo, hi = chi2_dist.ppf(alpha / 2, nu) / nu, chi2_dist.ppf(1 - alpha / 2, nu) / nu
    return {"n": int(len(obs)), "dof": round(nu, 1), "variance_factor": s2, "scale": float(np.sqrt(max(s2, 0.0))),
            "interval": [float(lo), float(hi)], "accepted": bool(lo <= s2 <= hi)}


def usbl_consistency(fx: FixSet, traj: Trajectory, cfg: NavConfig, window_s: float = 60.0,
                     alpha: float = 0.01) -> dict:
    """USBL range and bearing variance factors, and the windowed innovation test of the solution's covariance."""
    T = traj.world_T_x[fx.node]
    R = T[:, :3, :3]
    e = fx.z - (T[:, :3, 3] + np.einsum("nij,nj->ni", R, fx.arm))
    HPH = np.zeros((len(e), 3, 3))
    if traj.covariance is not None:
        for k in range(len(e)):
            H = point_jacobian(R[k], fx.arm[k])
            HPH[k] = H @ traj.covariance[fx.node[k]] @ H.T
    used = fx.used & ~fx.outlier
    # fixes the solution did not use: screen gross outliers on their innovation (the graph flags only its own)
    q3 = chi2_dist.ppf(cfg.outlier_chi2_quantile, 3)
    x2_innov = np.array([ek @ np.linalg.solve(C + P, ek) for ek, C, P in zip(e, fx.cov, HPH)])
    innov_out = ~fx.used & (x2_innov > q3)
    left_out = ~fx.used & ~innov_out
    keep = used | left_out
    A = _fix_axes(fx)
    out: dict = {"n_fixes": int(len(e)), "n_used": int(used.sum()), "n_left_out": int(left_out.sum()),
                 "n_flagged": int(fx.outlier.sum()), "n_left_out_flagged": int(innov_out.sum())}
    scales = {}
    for name, ax in (("range", 0), ("bearing", 1)):
        a = A[keep, ax]
        var_m = np.einsum("ni,nij,nj->n", a, fx.cov[keep], a)
        var_p = np.einsum("ni,nij,nj->n", a, HPH[keep], a)
        obs = np.einsum("ni,ni->n", a, e[keep]) ** 2
        u = used[keep]
        # a used fix: E[obs] = var_m - var_p (leverage); a left-out one: E[obs] = var_m + var_p
        obs_c = np.where(u, obs, obs - var_p)
        exp_c = np.where(u, np.maximum(var_m - var_p, 0.05 * var_m), var_m)
        vf = _variance_factor(obs_c, exp_c, 1.0 / var_m, alpha)
        out[name] = vf
        scales[name] = vf["scale"] if not vf["accepted"] and np.isfinite(vf["scale"]) else 1.0
    # windowed innovations of the left-out fixes: the solution's own covariance between fixes
    cov_fit = fx.cov
    if scales["range"] != 1.0 or scales["bearing"] != 1.0:
        cov_fit = fx.cov.copy()
        for k in range(len(e)):
            Sd = np.diag([scales["range"] ** 2, scales["bearing"] ** 2, scales["bearing"] ** 2])
            cov_fit[k] = A[k].T @ (Sd * (A[k] @ fx.cov[k] @ A[k].T)) @ A[k]
    idx = np.flatnonzero(left_out)
    out["windows"] = _window_test(fx.stamp_s[idx], e[idx, :2], cov_fit[idx, :2, :2], HPH[idx, :2, :2], window_s,
                                  alpha)
    return out


def _window_test(t, e, C, P, window_s, alpha) -> dict:
    if len(t) < 2:
        return {"n_windows": 0, "accepted": True}
    w = np.floor((t - t[0]) / window_s).astype(int)
    x2 = []
    for k in np.unique(w):
        m = w == k
        n = int(m.sum())
        if n < 2:
            continue
        S = C[m].sum(0) / n ** 2 + P[m].mean(0)
        eb = e[m].mean(0)
        x2.append(float(eb @ np.linalg.solve(S, eb)))
    if not x2:
        return {"n_windows": 0, "accepted": True}
    x2 = np.array(x2)
    thr = chi2_dist.ppf(TWO_SIGMA_P, 2)
    p = float(chi2_dist.sf(x2.sum(), 2 * len(x2)))
    return {"n_windows": int(len(x2)), "inside_2sigma_share": float(np.mean(x2 <= thr)),
            "mean_chi2_per_dof": float(x2.mean() / 2), "p_value": p, "accepted": bool(p >= alpha)}


def depth_consistency(residual: np.ndarray, sigma: float, var_pred: np.ndarray, alpha: float = 0.01) -> dict:
    """Variance factor of the depth factors (residual after the solve; var_pred: the posterior variance of each
    node's depth, its leverage)."""
    r = np.asarray(residual, float).ravel()
    var_m = np.full(len(r), sigma ** 2)
    return _variance_factor(r ** 2, np.maximum(var_m - np.asarray(var_pred, float), 0.05 * var_m), 1.0 / var_m,
                            alpha)


def dead_reckoning_fit(traj: Trajectory, fx: FixSet, cfg: NavConfig, alpha: float = 0.01) -> dict:
    """Heading rotation theta and DVL scale s (about the DR's start, plus a horizontal shift) that best fit the DR
    onto the fixes (weighted by their horizontal covariance, Huber-reweighted), with their standard errors, tested
    against the settings' priors: theta^2 / (sigma_prior^2 + se^2) > chi2_1^-1(1 - alpha) rejects."""
    T = traj.world_T_x[fx.node]
    p = (T[:, :3, 3] + np.einsum("nij,nj->ni", T[:, :3, :3], fx.arm))[:, :2]
    d = p - traj.world_T_x[0, :2, 3]
    z = fx.z[:, :2]
    keep = ~fx.outlier
    d, r0, W = d[keep], (z - p)[keep], np.linalg.inv(fx.cov[keep, :2, :2])
    if len(d) < 4:
        return {"n": int(len(d))}
    J = np.zeros((len(d), 2, 4))
    J[:, :, 0] = np.column_stack([-d[:, 1], d[:, 0]])  # d(Rz(theta) d)/d theta at 0
    J[:, :, 1] = d
    J[:, :, 2:] = np.eye(2)
    wt = np.ones(len(d))
    for _ in range(10):
        H = np.einsum("n,nki,nkl,nlj->ij", wt, J, W, J)
        b = np.einsum("n,nki,nkl,nl->i", wt, J, W, r0)
        x = np.linalg.solve(H, b)
        res = r0 - np.einsum("nki,i->nk", J, x)
        m = np.sqrt(np.einsum("ni,nij,nj->n", res, W, res))
        wt_new = np.minimum(1.0, 2.0 / np.maximum(m, 1e-9))
        if np.allclose(wt_new, wt):
            break
        wt = wt_new
    se = np.sqrt(np.diag(np.linalg.inv(H)))
    q = chi2_dist.ppf(1 - alpha, 1)
    th, s_th = np.rad2deg(x[0]), np.rad2deg(se[0])
    prior_th = cfg.heading_bias_sigma_deg
    out = {"n": int(len(d)), "rotation_deg": float(th), "rotation_se_deg": float(s_th), "scale": float(x[1]),
           "scale_se": float(se[1]), "shift_ne_m": x[2:].tolist()}
    out["rotation_accepted"] = bool(th ** 2 <= q * (prior_th ** 2 + s_th ** 2))
    out["scale_accepted"] = bool(x[1] ** 2 <= q * (cfg.dvl_scale_sigma ** 2 + se[1] ** 2))
    return out


def _fmt(v: float) -> float:
    """Two significant figures (a suggested setting, not a measurement)."""
    return float(f"{v:.2g}")


def suggestions(cfg: NavConfig, usbl: dict | None = None, depth: dict | None = None, dr_fit: dict | None = None,
                solution: str = "slam") -> tuple[dict, list[str]]:
    """Settings to change ({"nav.x": value}) and the findings in words, from the statistics above."""
    sug: dict[str, float] = {}
    words: list[str] = []
    if usbl:
        for name, key in (("range", "usbl_range_sigma_m"), ("bearing", "usbl_bearing_sigma_deg")):
            vf = usbl.get(name, {})
            # only an optimistic sigma breaks the covariances and the outlier test; a pessimistic one costs little
            # (the default USBL bearing model converts with the slant range, so its sigma reads ~0.7x here)
            if vf.get("accepted", True) or vf["scale"] < 1.0:
                continue
            new = _fmt(getattr(cfg, key) * vf["scale"])
            sug[f"nav.{key}"] = new
            words.append(f"USBL {name} residuals are {vf['scale']:.2f}x what nav.{key}={getattr(cfg, key)} "
                         f"predicts ({vf['n']} fixes): set nav.{key}={new}")
        w = usbl.get("windows", {})
        if not w.get("accepted", True):
            if solution == "dead_reckoning":
                msg = ("the dead reckoning drifts from the USBL fixes more than its covariance allows "
                       f"({100 * w['inside_2sigma_share']:.0f} % of {w['n_windows']} windows inside 2 sigma)")
            else:
                msg = ("the solution is further from the USBL fixes it left out than its covariance allows "
                       f"({100 * w['inside_2sigma_share']:.0f} % of {w['n_windows']} windows inside 2 sigma): the "
                       "compass deviation changes faster than modelled")
                step = _fmt(2 * cfg.heading_bias_step_sigma_deg)
                sug.setdefault("nav.heading_bias_step_sigma_deg", step)
                msg += f": set nav.heading_bias_step_sigma_deg={step}, or nav.usbl_mode=all"
            words.append(msg)
    if depth and not depth.get("accepted", True) and depth["scale"] > 1.0:
        new = _fmt(cfg.depth_sigma_m * depth["scale"])
        sug["nav.depth_sigma_m"] = new
        words.append(f"depth residuals are {depth['scale']:.2f}x what nav.depth_sigma_m={cfg.depth_sigma_m} "
                     f"predicts: set nav.depth_sigma_m={new}")
    if dr_fit and "rotation_deg" in dr_fit:
        if not dr_fit["rotation_accepted"]:
            new = _fmt(max(abs(dr_fit["rotation_deg"]) + dr_fit["rotation_se_deg"], cfg.heading_bias_sigma_deg))
            sug["nav.heading_bias_sigma_deg"] = new
            words.append(f"the fixes see the dead reckoning rotated by {dr_fit['rotation_deg']:.1f} +- "
                         f"{dr_fit['rotation_se_deg']:.1f} deg (a compass bias) against nav.heading_bias_sigma_deg="
                         f"{cfg.heading_bias_sigma_deg}: set nav.heading_bias_sigma_deg={new}")
        # a fitted "scale" of several percent is a heading-dependent distortion of the track, not the DVL's
        scale_seen = not dr_fit["scale_accepted"] and abs(dr_fit["scale"]) <= 0.05
        if scale_seen:
            new = _fmt(max(abs(dr_fit["scale"]) + dr_fit["scale_se"], cfg.dvl_scale_sigma))
            sug["nav.dvl_scale_sigma"] = new
            words.append(f"the fixes see the dead reckoning scaled by {100 * dr_fit['scale']:.1f} +- "
                         f"{100 * dr_fit['scale_se']:.1f} % (a DVL scale error) against nav.dvl_scale_sigma="
                         f"{cfg.dvl_scale_sigma}: set nav.dvl_scale_sigma={new}")
        w = (usbl or {}).get("windows", {})
        if not w.get("accepted", True) and dr_fit["rotation_accepted"] and not scale_seen:
            new = _fmt(2 * cfg.heading_bias_sigma_deg)
            sug.setdefault("nav.heading_bias_sigma_deg", new)
            words.append(f"no single rotation or scale explains the drift (a heading-dependent compass deviation): "
                         f"set nav.heading_bias_sigma_deg={new}")
    return sug, words


def graph_consistency(graph, sol, window_s: float = 60.0, alpha: float = 0.01) -> dict:
    """The statistics of a NavGraph's solution (NavSolution): USBL, depth; suggestions and findings."""
    cfg = graph.cfg
    body = sol.body
    out: dict = {}
    fx = usbl_fixes_of_graph(graph, None if sol.usbl is None else sol.usbl.outlier)
    if fx is not None:
        out["usbl"] = usbl_consistency(fx, body, cfg, window_s, alpha)
    if body.covariance is not None:
        # depth of the body origin: z row of the pose's translation, in world axes
        Rz = body.rotations[:, 2, :]
        var_p = np.einsum("ni,nij,nj->n", Rz, body.covariance[:, 3:, 3:], Rz)
    else:
        var_p = np.zeros(len(body))
    out["depth"] = depth_consistency(sol.depth.residual, cfg.depth_sigma_m, var_p, alpha)
    out["suggest"], out["findings"] = suggestions(cfg, out.get("usbl"), out["depth"], solution="slam")
    return out


def dead_reckoning_consistency(dr, nav, body_T_sensors: dict, cfg: NavConfig, window_s: float = 60.0,
                               alpha: float = 0.01) -> dict:
    """The dead reckoning against every USBL fix: windowed innovations and the rotation/scale fit."""
    fx = usbl_fixes_for_dead_reckoning(dr, nav, body_T_sensors, cfg)
    if fx is None:
        return {"usbl": None, "suggest": {}, "findings": []}
    u = usbl_consistency(fx, dr.body, cfg, window_s, alpha)
    fit = dead_reckoning_fit(dr.body, FixSet(fx.stamp_s, fx.node, fx.arm, fx.z, fx.cov, fx.ship_ne, fx.used,
                                             _innovation_outliers(fx, dr.body, cfg)), cfg, alpha)
    # the USBL's own sigmas are judged by the graph (its residuals see the fixes through the depth sensor)
    u_dr = {"windows": u["windows"]}
    sug, words = suggestions(cfg, u_dr, None, fit, solution="dead_reckoning")
    return {"usbl": u, "fit": fit, "suggest": sug, "findings": words}


def _innovation_outliers(fx: FixSet, traj: Trajectory, cfg: NavConfig) -> np.ndarray:
    T = traj.world_T_x[fx.node]
    e = fx.z - (T[:, :3, 3] + np.einsum("nij,nj->ni", T[:, :3, :3], fx.arm))
    q3 = chi2_dist.ppf(cfg.outlier_chi2_quantile, 3)
    out = np.zeros(len(e), bool)
    for k in range(len(e)):
        C = fx.cov[k]
        if traj.covariance is not None:
            H = point_jacobian(T[k, :3, :3], fx.arm[k])
            C = C + H @ traj.covariance[fx.node[k]] @ H.T
        out[k] = float(e[k] @ np.linalg.solve(C, e[k])) > q3
    return out
