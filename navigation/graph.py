"""The navigation factor graph (GTSAM): one Pose3 per stereo pair, solved by Levenberg-Marquardt or iSAM2.

Poses X(i) are world_T_body at the graph's node times: every image pair, plus intermediate nodes only where the
images leave gaps longer than `max_pose_gap_s` (descent, ascent, surface), so USBL and GPS fixes outside the image
span have a pose to attach to. Factors (navigation/factors.py): DVL+attitude odometry between consecutive nodes,
pressure depth, attitude (against an optional constant compass heading bias), USBL (robust, with the ship geometry's
covariance), GPS at the surface, and loop closures between image pairs (robust).

Outliers: USBL fixes and loop closures enter with an M-estimator. After that solve, each one whose squared
Mahalanobis residual exceeds the chi2 quantile `outlier_chi2_quantile` (3 or 6 degrees of freedom) is flagged and
the final solve (and its covariances) drops it.

Marginal covariances of every pose come from one elimination of the linearised graph into a Bayes tree, then a
top-down pass over its cliques (the Bayes-tree form of the Takahashi recursion): for a clique with frontal block F,
separator S, conditional R x_F + S_c x_S = d, Sigma_FS = -R^-1 S_c Sigma_SS and
Sigma_FF = R^-1 R^-T + R^-1 S_c Sigma_SS S_c^T R^-T, where Sigma_SS is read from the parent clique's joint.

Use:
    g = NavGraph(nav, body_T_sensors, cfg)          # builds the nav factors once
    sol = g.solve(loop_closures)                     # propose/verify/optimise: call again with more closures
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import W as W_KEY
from gtsam.symbol_shorthand import X
from scipy.linalg.lapack import dtrtri
from scipy.stats import chi2 as chi2_dist

from navigation import factors as F
from navigation.config import NavConfig
from navigation.dead_reckoning import (DeadReckoningResult, attitude_track, clean_series, dead_reckon,
                                       transform_covariances, usable_usbl)
from core.frames import invert_pose
from core.measurements import NavMeasurements, RelativePoseConstraint
from core.trajectory import Trajectory

logger = logging.getLogger(__name__)
BIAS = W_KEY(0)


@dataclass
class SensorResiduals:
    """Per-measurement residuals after the solve (measurement minus prediction), for plots and reports."""

    stamp_s: np.ndarray
    residual: np.ndarray  # (N, k)
    sigma: np.ndarray  # (N, k) 1-sigma of the measurement
    chi2: np.ndarray  # (N,) squared Mahalanobis residual
    used: np.ndarray  # (N,) bool: in the graph
    outlier: np.ndarray  # (N,) bool: flagged (and dropped from the final solve)
    measured: np.ndarray | None = None  # (N, k) the measurement itself (e.g. USBL north, east, depth)


@dataclass
class LoopClosureResult:
    i: int
    j: int
    chi2: float
    outlier: bool
    translation_error_m: float  # |t| of the residual, in camera j's frame
    rotation_error_deg: float


@dataclass
class NavSolution:
    camera: Trajectory  # world_T_cam_left at image pair stamps, with covariances
    body: Trajectory  # world_T_body at all graph nodes, with covariances
    at_images: Trajectory  # world_T_body at image pair stamps
    usbl: SensorResiduals | None
    gps: SensorResiduals | None
    depth: SensorResiduals
    heading: SensorResiduals
    loop_closures: list[LoopClosureResult]
    heading_bias_deg: float
    heading_bias_sigma_deg: float
    timings_s: dict[str, float]
    report: dict = field(default_factory=dict)
    values: gtsam.Values | None = None  # the final estimate (all keys), e.g. to warm-start or to inspect

    @property
    def usbl_outliers(self) -> np.ndarray:
        return np.zeros(0, bool) if self.usbl is None else self.usbl.outlier

    @property
    def loop_closure_outliers(self) -> np.ndarray:
        return np.array([lc.outlier for lc in self.loop_closures], bool)


def node_stamps(image_stamps: np.ndarray | None, t0: float, t1: float, max_gap_s: float) -> np.ndarray:
    """Image stamps plus fill-in nodes where nothing else is within max_gap_s / 2."""
    base = np.arange(t0, t1 + 1e-9, max_gap_s)
    base = np.append(base, t1) if base[-1] < t1 - 1e-6 else base
    if image_stamps is None or len(image_stamps) == 0:
        return base
    im = np.asarray(image_stamps, float)
    k = np.clip(np.searchsorted(im, base), 1, len(im) - 1)
    d = np.minimum(np.abs(base - im[k - 1]), np.abs(base - im[k]))
    if len(im) == 1:
        d = np.abs(base - im[0])
    keep = base[(d > max_gap_s / 2) & ((base < im[0]) | (base > im[-1]) | (d > max_gap_s / 2))]
    return np.unique(np.concatenate([im, keep]))


class NavGraph:
    """The navigation graph of one dive; navigation factors are built once, loop closures per solve."""

    def __init__(self, nav: NavMeasurements, body_T_sensors: dict[str, np.ndarray], cfg: NavConfig,
                 usbl_mode: str | None = None) -> None:
        t_build = time.perf_counter()
        self.nav, self.cfg = nav, cfg
        self.usbl_mode = usbl_mode or cfg.usbl_mode
        if self.usbl_mode not in ("all", "descent_ascent", "none"):
            raise ValueError(f"usbl_mode must be all, descent_ascent or none, got {self.usbl_mode!r}")
        eye = np.eye(4)
        self.body_T = {k: body_T_sensors.get(k, eye) for k in ("dvl", "depth", "attitude", "usbl", "cam_left",
                                                                "gps")}
        self.counts: dict[str, int] = {}
        dvl_t = nav.dvl.stamp_s[np.asarray(nav.dvl.valid, bool) & np.isfinite(nav.dvl.stamp_s)]
        img = None if nav.images is None else np.asarray(nav.images.stamp_s, float)
        t0 = float(np.nanmin(dvl_t)) if img is None else float(min(np.nanmin(dvl_t), img[0]))
        t1 = float(np.nanmax(dvl_t)) if img is None else float(max(np.nanmax(dvl_t), img[-1]))
        self.stamps = node_stamps(img, t0, t1, cfg.max_pose_gap_s)
        self.dr: DeadReckoningResult = dead_reckon(nav, body_T_sensors, cfg, extra_stamps_s=self.stamps)
        self.node_grid = np.searchsorted(self.dr.body.stamp_s, self.stamps)
        self.image_nodes = (np.searchsorted(self.stamps, img) if img is not None else np.zeros(0, int))
        self.n = len(self.stamps)
        self.initial = gtsam.Values()
        T0 = self.dr.body.world_T_x[self.node_grid]
        for i in range(self.n):
            self.initial.insert(X(i), gtsam.Pose3(T0[i]))
        self.graph = gtsam.NonlinearFactorGraph()
        self._build_nav_factors(T0)
        self.prealignment = self._prealign(T0)
        self.build_time_s = time.perf_counter() - t_build

    def _prealign(self, T0: np.ndarray) -> dict:
        """Start the solver from the DR rotated and shifted onto the position fixes the graph uses.

        A robust (Huber) fit of a heading rotation about the first pose plus a horizontal shift; the rotation is
        what a constant compass bias does to the DR, so it also initialises the bias pose. Without it, LM spends
        tens of iterations bending a 4-hour DR onto its end fixes through the robust USBL kernel.
        """
        rows = [r for r in (self.usbl_rows or []) if r[5] >= 0] + list(self.gps_rows or [])
        if len(rows) < 3:
            return {"applied": False}
        p0 = T0[0, :3, 3]
        P = np.array([T0[r[1], :3, 3] + T0[r[1], :3, :3] @ r[2] for r in rows])[:, :2] - p0[:2]
        Z = np.array([r[3][:2] for r in rows]) - p0[:2]
        S = np.array([np.sqrt(0.5 * np.trace(r[4][:2, :2])) for r in rows])
        fit_rot = self.cfg.estimate_heading_bias
        th, a, w = 0.0, np.zeros(2), np.ones(len(rows))
        prior = 1.0 / np.deg2rad(self.cfg.heading_bias_sigma_deg) ** 2
        for _ in range(15):
            c, sn = np.cos(th), np.sin(th)
            Rp = P @ np.array([[c, sn], [-sn, c]])
            res = Rp + a - Z
            J = np.zeros((len(rows), 2, 3))
            J[:, :, 0] = P @ np.array([[-sn, c], [-c, -sn]])
            J[:, :, 1:] = np.eye(2)
            wt = w / S ** 2
            H = np.einsum("n,nik,nil->kl", wt, J, J)
            b = -np.einsum("n,nik,ni->k", wt, J, res)
            H[0, 0] += prior
            b[0] -= prior * th
            if not fit_rot:
                H[0, :], H[:, 0], H[0, 0], b[0] = 0.0, 0.0, 1.0, 0.0
            d = np.linalg.solve(H, b)
            th, a = th + d[0], a + d[1:]
            rn = np.linalg.norm(res, axis=1) / S
            w = np.minimum(1.0, 3.0 / np.maximum(rn, 1e-9))
            if np.abs(d).max() < 1e-6:
                break
        Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
        for i in range(self.n):
            T = T0[i].copy()
            T[:3, :3] = Rz @ T[:3, :3]
            T[:3, 3] = Rz @ (T[:3, 3] - p0) + p0 + np.array([a[0], a[1], 0.0])
            self.initial.update(X(i), gtsam.Pose3(T))
        for k in self.bias_keys:
            self.initial.update(k, gtsam.Pose3(gtsam.Rot3(Rz), np.zeros(3)))
        return {"applied": True, "rotation_deg": float(np.rad2deg(th)), "shift_ne_m": a.tolist(),
                "n_fixes": len(rows)}

    # ---- construction ----
    def _build_nav_factors(self, T0: np.ndarray) -> None:
        cfg, g = self.cfg, self.graph
        dr, grid = self.dr, self.node_grid
        p3, white = dr.dvl_position_m, dr.white_var_m2
        Rm = T0[:, :3, :3]
        # odometry
        rot_var = np.deg2rad(cfg.odometry_rotation_sigma_deg) ** 2
        self.odometry_index = []
        for i in range(self.n - 1):
            a, b = grid[i], grid[i + 1]
            t_rel = Rm[i].T @ (p3[b] - p3[a])
            R_rel = Rm[i].T @ Rm[i + 1]
            dt = self.stamps[i + 1] - self.stamps[i]
            var_t = ((white[b] - white[a]) + (cfg.dvl_scale_sigma * np.linalg.norm(t_rel)) ** 2
                     + (cfg.odometry_velocity_floor_mps * dt) ** 2 + 1e-8)
            cov = np.diag([rot_var] * 3 + [var_t] * 3)
            # translation noise is isotropic in frame i; Between's tangent is in frame j: rotate it
            cov[3:, 3:] = R_rel.T @ cov[3:, 3:] @ R_rel
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R_rel, t_rel
            self.odometry_index.append(g.size())
            g.add(F.between_factor(X(i), X(i + 1), T, cov))
        # depth
        dep = clean_series("depth", self.nav.depth.stamp_s, self.nav.depth.depth_m, {})
        z = np.interp(self.stamps, dep.stamp_s, dep.values[:, 0])
        arm_d = self.body_T["depth"][:3, 3]
        self.depth_z = z
        if cfg.python_factors:
            for i in range(self.n):
                g.add(F.depth_factor(X(i), z[i], arm_d, cfg.depth_sigma_m))
        else:
            z0 = z - (Rm @ arm_d)[:, 2]
            for i in range(self.n):
                g.add(F.depth_factor_fast(X(i), z0[i], cfg.depth_sigma_m))
        # attitude (+ heading bias)
        att = attitude_track(self.nav, self.body_T["attitude"], {})
        r, p, h = att.rpy(self.stamps)
        self.heading_meas = h
        srp, sh = np.deg2rad(cfg.roll_pitch_sigma_deg), np.deg2rad(cfg.heading_sigma_deg)
        self.bias_index = np.zeros(self.n, int)
        self.bias_keys: list[int] = []
        if cfg.estimate_heading_bias:
            if cfg.heading_bias_interval_s > 0:
                self.bias_index = np.floor((self.stamps - self.stamps[0]) / cfg.heading_bias_interval_s).astype(int)
            nb = int(self.bias_index.max()) + 1
            self.bias_keys = [W_KEY(k) for k in range(nb)]
            for k in self.bias_keys:
                self.initial.insert(k, gtsam.Pose3())
            g.add(F.heading_bias_prior(self.bias_keys[0], np.deg2rad(cfg.heading_bias_sigma_deg)))
            step = gtsam.noiseModel.Diagonal.Sigmas(np.array(
                [1e-4, 1e-4, np.deg2rad(cfg.heading_bias_step_sigma_deg), 1e-2, 1e-2, 1e-2]))
            for a, b in zip(self.bias_keys[:-1], self.bias_keys[1:]):
                g.add(gtsam.BetweenFactorPose3(a, b, gtsam.Pose3(), step))
        for i in range(self.n):
            g.add(F.attitude_factor(X(i), Rm[i], T0[i, :3, 3], F.attitude_covariance(r[i], p[i], srp, sh),
                                    self.bias_keys[self.bias_index[i]] if self.bias_keys else None))
        # USBL
        self.usbl_rows = None
        if self.nav.usbl is not None and len(self.nav.usbl.stamp_s):
            self._build_usbl(T0, Rm, att)
        # weak prior on the first pose: keeps the graph solvable (and well conditioned) without fixes
        n_fix = (self.counts.get("usbl_used", 0) + (len(self.nav.gps.stamp_s) if self.nav.gps is not None else 0))
        sxy = 100.0 if n_fix else 1.0  # without fixes this is a gauge (GTSAM needs it well conditioned)
        g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(T0[0]), gtsam.noiseModel.Diagonal.Sigmas(
            np.array([0.5, 0.5, 3.0, sxy, sxy, sxy]))))
        # GPS
        self.gps_rows = None
        if self.nav.gps is not None and len(self.nav.gps.stamp_s):
            gs = clean_series("gps", self.nav.gps.stamp_s, self.nav.gps.position_ne_m, self.counts)
            depth_at = np.interp(gs.stamp_s, dep.stamp_s, dep.values[:, 0])
            keep = (depth_at <= cfg.gps_max_depth_m) & (gs.stamp_s >= self.stamps[0]) & (gs.stamp_s <= self.stamps[-1])
            self.counts["gps_below_surface"] = int((~keep).sum())
            noise = gtsam.noiseModel.Isotropic.Sigma(2, cfg.gps_sigma_m)
            noise3 = gtsam.noiseModel.Diagonal.Sigmas(np.array([cfg.gps_sigma_m, cfg.gps_sigma_m, F.HUGE_SIGMA]))
            rows = []
            nodes, arms = self._attach(gs.stamp_s[keep], self.body_T["gps"][:3, 3], Rm, att)
            for t, ne, node, arm in zip(gs.stamp_s[keep], gs.values[keep], nodes, arms):
                fi = g.size()
                if cfg.python_factors:
                    g.add(F.position_factor(X(node), np.array([ne[0], ne[1], 0.0]), arm, noise, dims=(0, 1)))
                else:
                    p0 = np.array([ne[0], ne[1], 0.0]) - Rm[node] @ arm
                    g.add(F.position_factor_fast(X(node), p0, noise3))
                rows.append((t, node, arm, np.array([ne[0], ne[1]]), np.eye(2) * cfg.gps_sigma_m ** 2, fi))
            self.gps_rows = rows

    def _attach(self, ts: np.ndarray, arm: np.ndarray, Rm: np.ndarray, att) -> tuple[np.ndarray, np.ndarray]:
        """Nearest node of each time and the lever arm from it to the sensor at that time (DVL-integrated offset,
        in the node's body frame). Returns (nodes (N,), arms (N, 3))."""
        ts = np.atleast_1d(np.asarray(ts, float))
        if len(ts) == 0:
            return np.zeros(0, int), np.zeros((0, 3))
        k = np.clip(np.searchsorted(self.stamps, ts), 1, self.n - 1)
        nodes = np.where(np.abs(self.stamps[k] - ts) < np.abs(self.stamps[k - 1] - ts), k, k - 1)
        p3 = self.dr.dvl_position_m
        grid_t = self.dr.body.stamp_s
        pt = np.column_stack([np.interp(ts, grid_t, p3[:, c]) for c in range(3)])
        Rt = att.world_R_body(ts)
        d = pt - p3[self.node_grid[nodes]] + Rt @ arm
        return nodes, np.einsum("nji,nj->ni", Rm[nodes], d)

    def _build_usbl(self, T0, Rm, att) -> None:
        cfg, g = self.cfg, self.graph
        u, _ = usable_usbl(self.nav, cfg, self.counts)
        img = None if self.nav.images is None else self.nav.images.stamp_s
        inside = (u.stamp_s >= self.stamps[0]) & (u.stamp_s <= self.stamps[-1])
        self.counts["usbl_outside_nav"] = int((~inside).sum())
        if self.usbl_mode == "none":
            use = np.zeros(len(u.stamp_s), bool)
        elif self.usbl_mode == "descent_ascent" and img is not None and len(img):
            use = inside & ((u.stamp_s < img[0]) | (u.stamp_s > img[-1]))
        else:
            use = inside
        rows = []
        sb = np.deg2rad(cfg.usbl_bearing_sigma_deg)
        nodes, arms = self._attach(u.stamp_s, self.body_T["usbl"][:3, 3], Rm, att)
        for k in range(len(u.stamp_s)):
            t, v = u.stamp_s[k], u.values[k]
            if not inside[k]:
                continue
            node, arm = int(nodes[k]), arms[k]
            cov = F.usbl_covariance(v[:3], v[3:5], cfg.usbl_range_sigma_m, sb, cfg.usbl_sigma_m)
            fi = -1
            if use[k]:
                fi = g.size()
                noise = F.robust(gtsam.noiseModel.Gaussian.Covariance(cov), cfg.robust_kernel, cfg.robust_k)
                if cfg.python_factors:
                    g.add(F.position_factor(X(node), v[:3], arm, noise))
                else:
                    g.add(F.position_factor_fast(X(node), v[:3] - Rm[node] @ arm, noise))
            rows.append((t, node, arm, v[:3], cov, fi))
        self.usbl_rows = rows
        self.counts["usbl_used"] = int(sum(r[5] >= 0 for r in rows))

    def closure_factor(self, c: RelativePoseConstraint, robust_kind: str | None) -> gtsam.BetweenFactorPose3:
        """A loop closure between image pairs c.i, c.j as a factor between their body poses."""
        if not (0 <= c.i < len(self.image_nodes) and 0 <= c.j < len(self.image_nodes)):
            raise ValueError(f"loop closure {c.i}-{c.j}: pair index out of range (0..{len(self.image_nodes) - 1})")
        C = self.body_T["cam_left"]
        Zb = C @ np.asarray(c.cam_i_T_cam_j, float) @ invert_pose(C)
        A = F_adjoint(C)
        cov = A @ np.asarray(c.covariance, float) @ A.T
        return F.between_factor(X(int(self.image_nodes[c.i])), X(int(self.image_nodes[c.j])), Zb, cov,
                                robust_kind, self.cfg.robust_k)

    # ---- solving ----
    _nav_only: gtsam.Values | None = None

    def nav_only_estimate(self) -> gtsam.Values:
        """The solution of the navigation factors alone (cached: the start of every solve with loop closures)."""
        if self._nav_only is None:
            self._nav_only = self.optimise(self.graph, self.initial)
        return self._nav_only

    def optimise(self, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                 max_iterations: int | None = None, ordering: gtsam.Ordering | None = None) -> gtsam.Values:
        if self.cfg.solver == "isam2":
            return self._optimise_isam2(graph, initial)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations or self.cfg.max_iterations)
        # METIS orders these survey graphs (a grid of tracks tied by closures) much faster than COLAMD, with as
        # little fill (docs/performance.md); one ordering serves every run over the same keys.
        params.setOrdering(ordering if ordering is not None else gtsam.Ordering.MetisNonlinearFactorGraph(graph))
        params.setRelativeErrorTol(self.cfg.relative_error_tol)
        params.setAbsoluteErrorTol(1e-6)
        # Below 1e-6 the Gauss-Newton-like steps overshoot here and LM wastes a second solve per iteration.
        params.setlambdaLowerBound(1e-6)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
        result = opt.optimize()
        logger.debug("LM: %d iterations, error %.4g -> %.4g", opt.iterations(), graph.error(initial),
                     graph.error(result))
        return result

    def _optimise_isam2(self, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values) -> gtsam.Values:
        """Feed poses in time order, cfg.isam2_batch_poses at a time, each factor once all its keys exist."""
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.01)
        params.relinearizeSkip = 1
        isam = gtsam.ISAM2(params)
        # node index of each factor = max pose index among its keys (the bias key counts as 0)
        factor_node = np.zeros(graph.size(), int)
        for fi in range(graph.size()):
            f = graph.at(fi)
            if f is None:
                factor_node[fi] = -1
                continue
            idx = [gtsam.Symbol(k).index() if gtsam.Symbol(k).chr() == ord("x") else 0 for k in f.keys()]
            factor_node[fi] = max(idx)
        order = np.argsort(factor_node, kind="stable")
        est = None
        pos = 0
        step = max(1, self.cfg.isam2_batch_poses)
        for start in range(0, self.n, step):
            stop = min(self.n, start + step)
            new_f = gtsam.NonlinearFactorGraph()
            while pos < len(order) and factor_node[order[pos]] < stop:
                if factor_node[order[pos]] >= 0:
                    new_f.add(graph.at(int(order[pos])))
                pos += 1
            new_v = gtsam.Values()
            if start == 0:
                for k in self.bias_keys:
                    new_v.insert(k, initial.atPose3(k))
            for i in range(start, stop):
                T = initial.atPose3(X(i))
                if est is not None and i > 0:
                    # chain the DR increment onto the current estimate of the previous pose
                    prev = est.atPose3(X(i - 1)) if est.exists(X(i - 1)) else new_v.atPose3(X(i - 1))
                    T = prev.compose(initial.atPose3(X(i - 1)).between(T))
                new_v.insert(X(i), T)
            isam.update(new_f, new_v)
            est = isam.calculateEstimate()
        for _ in range(3):  # let the last relinearisations settle
            isam.update()
        return isam.calculateEstimate()

    def solve(self, loop_closures: list[RelativePoseConstraint] | tuple = (), covariances: bool | None = None,
              initial: gtsam.Values | None = None) -> NavSolution:
        """Robust solve, outlier flagging, final solve without the outliers, marginal covariances."""
        cfg = self.cfg
        ordering = None
        timings = {"build": self.build_time_s}
        t = time.perf_counter()
        if initial is None:
            initial = self.nav_only_estimate()
        timings["nav_only_solve"] = time.perf_counter() - t
        t = time.perf_counter()
        g = gtsam.NonlinearFactorGraph(self.graph)
        lc_index = []
        for c in loop_closures:
            lc_index.append(g.size())
            g.add(self.closure_factor(c, cfg.robust_kernel))
        values = initial
        if loop_closures:
            # Least squares first (convex from the nav-only estimate, a few iterations), then the robust kernel from
            # there: the inliers then start near their minimum and the outliers stand out. Straight from the nav-only
            # estimate every closure sits deep in the kernel's tail and LM crawls.
            g_ls = gtsam.NonlinearFactorGraph(self.graph)
            for c in loop_closures:
                g_ls.add(self.closure_factor(c, None))
            ordering = gtsam.Ordering.MetisNonlinearFactorGraph(g_ls)
            values = self.optimise(g_ls, values, max_iterations=3, ordering=ordering)
            timings["least_squares_solve"] = time.perf_counter() - t
            t = time.perf_counter()
        if loop_closures or initial is not self._nav_only:
            values = self.optimise(g, values, max_iterations=cfg.robust_max_iterations,
                                   ordering=ordering if loop_closures else None)
        timings["robust_solve"] = time.perf_counter() - t

        # flag outliers with the Gaussian (non-robust) residuals
        t = time.perf_counter()
        q3, q6 = chi2_dist.ppf(cfg.outlier_chi2_quantile, 3), chi2_dist.ppf(cfg.outlier_chi2_quantile, 6)
        usbl_out = []
        if self.usbl_rows:
            for (ts, node, arm, z, cov, fi) in self.usbl_rows:
                e = _point(values, node, arm) - z
                usbl_out.append(fi >= 0 and float(e @ np.linalg.solve(cov, e)) > q3)
        lc_chi2, lc_out = [], []
        for c in loop_closures:
            f = self.closure_factor(c, None)
            e = f.unwhitenedError(values)
            info = np.linalg.inv(F_adjoint(self.body_T["cam_left"]) @ c.covariance @
                                 F_adjoint(self.body_T["cam_left"]).T)
            x2 = float(e @ info @ e)
            lc_chi2.append(x2)
            lc_out.append(x2 > q6)
        drop = [fi for (row, o) in zip(self.usbl_rows or [], usbl_out) if o for fi in [row[5]]]
        drop += [fi for fi, o in zip(lc_index, lc_out) if o]
        timings["flag"] = time.perf_counter() - t
        t = time.perf_counter()
        dropset = set(drop)
        # inlier loop closures: Gaussian in the final solve (their weights would shrink the covariances otherwise)
        final_g = gtsam.NonlinearFactorGraph()
        lc_set = set(lc_index)
        lc_by_index = dict(zip(lc_index, loop_closures))
        for fi in range(g.size()):
            if fi in dropset:
                continue
            if fi in lc_set:
                final_g.add(self.closure_factor(lc_by_index[fi], None))
            else:
                final_g.add(g.at(fi))
        if drop or lc_index:
            values = self.optimise(final_g, values, ordering=ordering)
        timings["final_solve"] = time.perf_counter() - t
        t = time.perf_counter()
        covs, draws = None, None
        if covariances if covariances is not None else cfg.compute_covariances:
            try:
                keys = [X(i) for i in range(self.n)]
                btc = BayesTreeCovariance(final_g, values)
                covs = btc.marginals(keys + list(self.bias_keys))
                if cfg.posterior_samples > 0:
                    draws = btc.samples(keys, cfg.posterior_samples)
            except RuntimeError as e:  # gtsam's IndeterminateLinearSystem: report, keep the estimate
                logger.warning("marginal covariances failed (%s); the solution has none",
                               str(e).strip().splitlines()[0])
                self.counts["covariances_failed"] = 1
        timings["covariances"] = time.perf_counter() - t
        return self._solution(values, covs, usbl_out, loop_closures, lc_chi2, lc_out, timings,
                              n_factors=final_g.size(), draws=draws)

    def _solution(self, values, covs, usbl_out, loop_closures, lc_chi2, lc_out, timings, n_factors,
                  draws=None) -> NavSolution:
        T = np.array([values.atPose3(X(i)).matrix() for i in range(self.n)])
        cov = None if covs is None else np.array([covs[X(i)] for i in range(self.n)])
        smp = None if draws is None else np.array([draws[X(i)] for i in range(self.n)], np.float32)
        body = Trajectory(self.stamps, T, cov, np.arange(self.n), {"frame": "body"}, smp)
        at_images = body.subset(self.image_nodes)
        at_images.ids = np.arange(len(self.image_nodes))
        C = self.body_T["cam_left"]
        A = F_adjoint(invert_pose(C))  # tangent errors of world_T_body -> of world_T_cam = world_T_body @ C
        camera = Trajectory(at_images.stamp_s, at_images.world_T_x @ C,
                            None if cov is None else transform_covariances(at_images.covariance, C),
                            np.arange(len(self.image_nodes)), {"frame": "cam_left"},
                            None if smp is None else (at_images.samples @ A.T.astype(np.float32)))
        usbl = _residuals(self.usbl_rows, values, usbl_out) if self.usbl_rows else None
        gps = _residuals(self.gps_rows, values, [False] * len(self.gps_rows), dims=(0, 1)) if self.gps_rows else None
        arm_d = self.body_T["depth"][:3, 3]
        zp = np.array([_point(values, i, arm_d)[2] for i in range(self.n)])
        dres = self.depth_z - zp
        depth = SensorResiduals(self.stamps, dres[:, None], np.full((self.n, 1), self.cfg.depth_sigma_m),
                                (dres / self.cfg.depth_sigma_m) ** 2, np.ones(self.n, bool), np.zeros(self.n, bool))
        biases = np.array([F.heading_bias_rad(values.atPose3(k)) for k in self.bias_keys]) if self.bias_keys \
            else np.zeros(1)
        bias = float(np.mean(biases))
        bias_sd = (float(np.sqrt(np.mean([covs[k][2, 2] for k in self.bias_keys])))
                   if covs is not None and self.bias_keys else float("nan"))
        yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0])
        hres = np.angle(np.exp(1j * (self.heading_meas - yaw - biases[self.bias_index])))
        sh = np.deg2rad(self.cfg.heading_sigma_deg)
        heading = SensorResiduals(self.stamps, hres[:, None], np.full((self.n, 1), sh), (hres / sh) ** 2,
                                  np.ones(self.n, bool), np.zeros(self.n, bool))
        lcs = []
        for c, x2, o in zip(loop_closures, lc_chi2, lc_out):
            f = self.closure_factor(c, None)
            e = f.unwhitenedError(values)
            lcs.append(LoopClosureResult(int(c.i), int(c.j), float(x2), bool(o), float(np.linalg.norm(e[3:])),
                                         float(np.rad2deg(np.linalg.norm(e[:3])))))
        report = {"prealignment": self.prealignment, "n_poses": self.n, "n_image_poses": len(self.image_nodes),
                  "n_factors": int(n_factors),
                  "usbl_mode": self.usbl_mode, "counts": dict(self.counts), "dead_reckoning": self.dr.report,
                  "usbl_used": int(0 if usbl is None else usbl.used.sum()),
                  "usbl_outliers": int(0 if usbl is None else usbl.outlier.sum()),
                  "usbl_outlier_stamps_s": [] if usbl is None else usbl.stamp_s[usbl.outlier].tolist(),
                  "loop_closures": len(lcs), "loop_closure_outliers": int(sum(lc.outlier for lc in lcs)),
                  "loop_closure_outlier_pairs": [[lc.i, lc.j] for lc in lcs if lc.outlier],
                  "heading_bias_deg": float(np.rad2deg(bias)),
                  "heading_bias_deg_per_node": np.rad2deg(biases).round(3).tolist(), "timings_s": timings}
        return NavSolution(camera, body, at_images, usbl, gps, depth, heading, lcs, float(np.rad2deg(bias)),
                           float(np.rad2deg(bias_sd)), timings, report, values)


def F_adjoint(T: np.ndarray) -> np.ndarray:
    return gtsam.Pose3(np.asarray(T, float)).AdjointMap()


def _point(values: gtsam.Values, node: int, arm: np.ndarray) -> np.ndarray:
    T = values.atPose3(X(int(node)))
    return T.translation() + T.rotation().matrix() @ arm


def _residuals(rows, values, outlier, dims=(0, 1, 2)) -> SensorResiduals:
    d = list(dims)
    st = np.array([r[0] for r in rows])
    res = np.array([r[3][: len(d)] - _point(values, r[1], r[2])[d] for r in rows])
    sig = np.array([np.sqrt(np.diag(r[4])[: len(d)]) for r in rows])
    x2 = np.array([float(e @ np.linalg.solve(r[4][: len(d), : len(d)], e)) for e, r in zip(res, rows)])
    used = np.array([r[5] >= 0 for r in rows])
    meas = np.array([r[3][: len(d)] for r in rows])
    return SensorResiduals(st, res, sig, x2, used, np.asarray(outlier, bool), meas)


def marginal_covariances(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int],
                         ordering: str = "metis") -> dict[int, np.ndarray]:
    """Marginal covariance of every key, from one Bayes tree (see the module docstring); matches gtsam.Marginals."""
    return BayesTreeCovariance(graph, values, ordering).marginals(keys)


class BayesTreeCovariance:
    """The linearised graph eliminated once into a Bayes tree, then walked top-down for the marginal covariance of
    every key or for samples of the joint posterior."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ordering: str = "metis"):
        lin = graph.linearize(values)
        order = (gtsam.Ordering.MetisGaussianFactorGraph(lin) if ordering == "metis"
                 else gtsam.Ordering.ColamdGaussianFactorGraph(lin))
        bt = lin.eliminateMultifrontal(order)
        # first frontal key -> (frontal keys, separator keys, R^-1, S, parent's first frontal key); unit noise
        self.cliques: dict[int, tuple] = {}
        for k in values.keys():  # every clique, including those that hold none of the keys asked (a bias-only root)
            c = bt[k]
            cond = c.conditional()
            ffk = cond.firstFrontalKey()
            if ffk in self.cliques:
                continue
            allk = list(cond.keys())
            R = cond.R()
            nf, acc = 0, 0
            while acc < R.shape[0]:
                acc += _key_dim(values, allk[nf])
                nf += 1
            model = cond.get_model()
            S = cond.S() if len(allk) > nf else np.zeros((R.shape[0], 0))
            if model is not None:
                sig = np.asarray(model.sigmas())
                if not np.allclose(sig, 1.0):
                    R, S = R / sig[:, None], S / sig[:, None]
            Rinv, info = dtrtri(np.asarray(R, order="F"), lower=0)  # (scipy's solve_triangular costs ms per call)
            if info != 0:
                raise np.linalg.LinAlgError(f"singular conditional at key {gtsam.DefaultKeyFormatter(ffk)}")
            p = c.parent()
            pk = None if (p is None or c.isRoot()) else p.conditional().firstFrontalKey()
            # copies: gtsam hands out views into the Bayes tree, which goes when __init__ returns
            self.cliques[ffk] = (allk[:nf], allk[nf:], Rinv, np.array(S, dtype=float, copy=True), pk)
        self.children: dict[int | None, list[int]] = {}
        for ffk, (_, _, _, _, pk) in self.cliques.items():
            self.children.setdefault(pk, []).append(ffk)
        self._values = values

    def _index(self, keys) -> tuple[dict[int, slice], int]:
        idx, o = {}, 0
        for k in keys:
            d = _key_dim(self._values, k)
            idx[k] = slice(o, o + d)
            o += d
        return idx, o

    def marginals(self, keys: list[int]) -> dict[int, np.ndarray]:
        cliques, children = self.cliques, self.children
        out: dict[int, np.ndarray] = {}
        joints: dict[int, tuple[dict[int, slice], np.ndarray]] = {}
        stack = list(children.get(None, []))  # depth-first, top-down
        while stack:
            ffk = stack.pop()
            fk, sk, Rinv, S, pk = cliques[ffk]
            P = Rinv @ Rinv.T
            if sk:
                pidx, pJ = joints[pk]
                sel = np.concatenate([np.arange(pidx[k].start, pidx[k].stop) for k in sk])
                Sss = pJ[np.ix_(sel, sel)]
                M = Rinv @ S
                Sfs = -M @ Sss
                Sff = P + M @ Sss @ M.T
                J = np.block([[Sff, Sfs], [Sfs.T, Sss]])
            else:
                J = P
            idx, _ = self._index(fk + sk)
            for k in fk:
                blk = J[idx[k], idx[k]]
                out[k] = 0.5 * (blk + blk.T)
            kids = children.get(ffk, [])
            if kids:
                joints[ffk] = (idx, J)
                stack.extend(kids)
            # a parent's joint is no longer needed once all its children are done: free lazily
            if pk is not None and pk in joints and all(ch in out or cliques[ch][0][0] in out
                                                       for ch in children.get(pk, [])):
                del joints[pk]
        return {k: out[k] for k in keys}

    def samples(self, keys: list[int], n_samples: int, seed: int = 0) -> dict[int, np.ndarray]:
        """(n_samples, dim) draws of each key's tangent-space error from the joint Gaussian posterior: the sample
        covariance of any set of keys approximates their joint covariance (e.g. of two poses far apart in time, which
        the marginals alone cannot give). Top-down ancestral sampling: dx_F = R^-1 (z - S dx_S), z ~ N(0, I).
        Each clique draws from its own seeded stream, so the samples do not depend on the traversal order."""
        cliques, children = self.cliques, self.children
        draws: dict[int, np.ndarray] = {}  # key -> (dim, n_samples)
        stack = list(children.get(None, []))
        while stack:
            ffk = stack.pop()
            fk, sk, Rinv, S, _ = cliques[ffk]
            z = np.random.default_rng([seed, int(ffk)]).standard_normal((Rinv.shape[0], n_samples))
            if sk:
                z -= S @ np.concatenate([draws[k] for k in sk])
            x = Rinv @ z
            idx, _ = self._index(fk)
            for k in fk:
                draws[k] = x[idx[k]]
            stack.extend(children.get(ffk, []))
        return {k: draws[k].T for k in keys}


def _key_dim(values: gtsam.Values, key: int) -> int:
    return 6  # every variable of the nav graph is a Pose3 (poses and the heading-bias pose)


def solve(nav: NavMeasurements, body_T_sensors: dict[str, np.ndarray], cfg: NavConfig,
          loop_closures: list[RelativePoseConstraint] | tuple = (), usbl_mode: str | None = None) -> NavSolution:
    """Build the graph and solve it (see NavGraph for repeated solves with growing loop-closure sets)."""
    g = NavGraph(nav, body_T_sensors, cfg, usbl_mode=usbl_mode)
    sol = g.solve(loop_closures)
    logger.info("slam (%s USBL, %d loop closures): %d poses, %d USBL outliers, %d closure outliers in %.1f s",
                g.usbl_mode, len(loop_closures), g.n, sol.report["usbl_outliers"],
                sol.report["loop_closure_outliers"], sum(sol.timings_s.values()))
    return sol
